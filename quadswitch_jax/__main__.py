from quadswitch_jax.cli import main

raise SystemExit(main())
