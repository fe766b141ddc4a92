"""``yade -L`` start-up hook that keeps YADE from opening any network port.

YADE's launcher calls ``yade.remote.runServers()`` before it runs the user script; that opens
a Python console on 0.0.0.0:9000 and an unauthenticated XML-RPC server on 0.0.0.0:21000
(stack facts). There is no switch to turn them off. ``yade -L micro_yade.cell.noremote``
imports this module before YADE itself, and it installs an import hook that replaces
``runServers`` by a no-op as soon as ``yade.remote`` is loaded.

The job script checks :data:`ACTIVE` and that the no-op is in place before it does anything,
so a job launched without the hook fails at once instead of running with open ports.
"""

import importlib.abc
import importlib.machinery
import sys

#: Set once the hook has replaced ``yade.remote.runServers``.
ACTIVE = False


def no_servers(*args, **kwargs):
    """Replacement for ``yade.remote.runServers``: open nothing."""
    return None


class _Loader(importlib.abc.Loader):
    def __init__(self, inner):
        self._inner = inner

    def create_module(self, spec):
        return self._inner.create_module(spec)

    def exec_module(self, module):
        global ACTIVE
        self._inner.exec_module(module)
        module.runServers = no_servers
        ACTIVE = True


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name != "yade.remote":
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is None or spec.loader is None:
            return spec
        spec.loader = _Loader(spec.loader)
        return spec


if not any(isinstance(f, _Finder) for f in sys.meta_path):
    sys.meta_path.insert(0, _Finder())
