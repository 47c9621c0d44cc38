"""jax-md's modules, imported without its package ``__init__``.

``import jax_md`` imports every jax-md module, its neural networks and rigid
bodies included, which costs seconds per process; jaxwave uses only
``partition`` (and ``minimize`` for random packings), which import a few
light modules of their own. :func:`module` imports just those. A later
``import jax_md`` by anyone still runs the real package ``__init__``, which
finds the modules already imported and binds them: one module object each.
"""

import importlib
import importlib.util
import sys
import threading
import types

_LOCK = threading.Lock()


def module(name: str) -> types.ModuleType:
    """The module ``jax_md.<name>`` (e.g. "partition"), importing only what it imports."""
    full = f"jax_md.{name}"
    with _LOCK:
        if full in sys.modules:
            return sys.modules[full]
        if "jax_md" in sys.modules:          # the real package is here already
            return importlib.import_module(full)
        spec = importlib.util.find_spec("jax_md")
        if spec is None:
            raise ImportError("jaxwave needs jax-md: pip install jax-md")
        bare = types.ModuleType("jax_md")
        bare.__path__, bare.__spec__ = list(spec.submodule_search_locations), spec
        sys.modules["jax_md"] = bare
        try:
            return importlib.import_module(full)
        finally:
            del sys.modules["jax_md"]        # the next ``import jax_md`` runs the real __init__
