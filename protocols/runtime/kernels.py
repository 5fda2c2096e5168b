"""A node's numba kernels in their two forms: compiled, and the pure-Python twin of the same source.

The twin runs each kernel's `.py_func` with the calls between kernels rebound to the other twins
(never to a compiled kernel): the reference path the tests compare the compiled kernels with, and
what a debugger can step through. Node runtime shared by the plant and the controller; it imports
no numba itself (the kernels' module does), holds no thread and reads no clock.
"""

from __future__ import annotations

import types
from collections.abc import Mapping
from types import SimpleNamespace
from typing import Any


def twins(compiled: Mapping[str, Any], scope: Mapping[str, Any]) -> tuple[SimpleNamespace, SimpleNamespace]:
    """(the pure-Python twins, the compiled kernels), each by the names of `compiled`; `scope` is the
    kernels' module globals (the twins resolve their constants and each other there)."""
    own = dict(scope)
    funcs = {fn.py_func.__name__: types.FunctionType(fn.py_func.__code__, own, fn.py_func.__name__)
             for fn in compiled.values()}
    own.update(funcs)
    return (SimpleNamespace(**{name: funcs[fn.py_func.__name__] for name, fn in compiled.items()}),
            SimpleNamespace(**compiled))
