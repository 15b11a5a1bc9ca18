"""What produced an output, in one record every command writes with the same keys: the command line, the
versions a result depends on, the interpreter, OS, backend, device count and float width
(``summary.json``'s, ``tuned_gains.json``'s and the analysis report's ``provenance``)."""

from __future__ import annotations

import platform

import jax
import numpy as np


def versions() -> dict:
    """``{"quadswitch_jax", "jax", "numpy"}``: the versions a result depends on (part of a sweep's identity)."""
    from quadswitch_jax.version import __version__

    return {"quadswitch_jax": __version__, "jax": jax.__version__, "numpy": np.__version__}


def command_line(argv) -> list[str]:
    """The command as typed: ``["quadswitch", <sub-command>, <options>...]`` for the CLI's ``argv``."""
    return ["quadswitch", *(str(a) for a in argv)]


def provenance(argv=None, **inputs) -> dict:
    """The record: ``command`` (:func:`command_line`, None outside the CLI), :func:`versions`, ``python``,
    ``platform``, ``backend``, ``devices`` (this process's), ``dtype`` (``float64`` under
    ``jax_enable_x64``, else ``float32``), then ``inputs`` (the scenario, config, spec, settings, ...)."""
    return {"command": None if argv is None else command_line(argv), **versions(),
            "python": platform.python_version(), "platform": platform.platform(), "backend": jax.default_backend(),
            "devices": len(jax.devices()), "dtype": "float64" if jax.config.jax_enable_x64 else "float32", **inputs}
