"""Imported first by :mod:`quadjax.envs`: without the ``rl`` extra, a sentence instead of a bare ModuleNotFoundError."""

import importlib.util

for _dep in ("brax", "gymnasium"):
    if importlib.util.find_spec(_dep) is None:
        raise ImportError(
            f"quadjax.envs needs {_dep}, which is in the rl extra: pip install 'quadjax[rl]' "
            "(in this repository: make venv-rl, then .venv-rl/bin/python)"
        )
