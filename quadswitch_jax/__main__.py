from quadswitch_jax.cli import entry

entry()
