"""torch.compile with a fallback to eager code: the one helper behind every compiled path (the Longhorn
scan blocks, the Longhorn control step, the policy's step encoder)."""
from __future__ import annotations

import warnings
from collections.abc import Callable

import torch


def _call(fn: Callable, *args):
    return fn(*args)


class CompiledOrEager:
    """``fn`` run through ``torch.compile(fn, **options)``, built on the first call; if compiling or running
    the compiled code fails, one warning and ``fn`` itself from then on.

    The failure is remembered here (:attr:`failed`), on the object that owns the compiled path, so one
    object's failure never switches off another's. Give it an unbound function that takes its module as an
    argument, not a bound method: a copy of the module (``copy.deepcopy``) then runs its own weights
    (torch.compile guards on the module it is given), where a compiled bound method would keep the
    original's.

    Args:
        fn: the eager function.
        what: what it computes, for the warning ("the Longhorn step").
        options: keyword arguments of ``torch.compile`` (e.g. ``dynamic=False, fullgraph=True``).
    """

    def __init__(self, fn: Callable, what: str, **options):
        self.fn, self.what, self.options = fn, what, options
        self.compiled: Callable | None = None
        self.failed = False

    def __call__(self, *args, call: Callable = _call):
        """``fn(*args)``, compiled unless compiling has failed here.

        ``call(f, *args)`` is how the chosen function is run (e.g. under activation checkpointing); after a
        failure the eager function goes through a fresh ``call``, so nothing of the failed attempt is kept.
        """
        if not self.failed:
            try:
                if self.compiled is None:
                    self.compiled = torch.compile(self.fn, **self.options)
                return call(self.compiled, *args)
            except Exception as exc:  # noqa: BLE001 - any compiler failure: the same eager code
                warnings.warn(f"torch.compile of {self.what} failed ({exc!r}); running eagerly")
                self.failed = True
        return call(self.fn, *args)

    def __getstate__(self) -> dict:
        # a compiled function does not pickle; a copy compiles again on its first call
        return {**self.__dict__, "compiled": None}
