"""Checking user arrays of numbers: :func:`as_action_array`, real numbers only, as float64.

numpy's float conversion accepts more than numbers: ``np.array(["0.05"], dtype=float)`` parses the
string, ``None`` becomes NaN in an object array, a complex number loses its imaginary part (with at most
a warning) and ``True`` becomes 1.0. Every place where a user's actions (or other arrays of numbers)
enter the library converts them with :func:`as_action_array` instead, which refuses all of these with a
``ValueError`` naming the argument, the value and what was expected.

The dict envs (``swarm_comm_v0``, ``CCBFShield``) hold one action per agent; they stack them in one call
and, only if that fails, check each agent's action alone so that the error names the agent::

    rows = [actions[a] for a in agents]
    try:
        u = as_action_array(rows, "actions", (len(agents), 2))
    except ValueError:
        for a in agents:                          # the first bad agent raises, named
            as_action_array(actions[a], f"action of {a}", (2,))
        raise                                     # (not reached: some agent's action is bad)
"""

from __future__ import annotations

import math
import numbers
import operator
from collections.abc import Sequence
from typing import Any

import numpy as np

REAL_KINDS = "iuf"   # numpy dtype kinds of real numbers: signed and unsigned integers, floats (not bool "b")
EXPECTED = "real numbers (int or float; not bool, complex, str, bytes or None)"

_DTYPE = operator.attrgetter("dtype")
_F64 = np.dtype(np.float64)
# the native-order real dtypes of at most 8 bytes (the fast path's set test; anything else, e.g. a
# big-endian '>f8' or a long double, takes the general path, which accepts it too where it is real)
_FAST_DTYPES = frozenset(np.dtype(c) for c in "bhilqpBHILQPefd")
_FAST_TYPES = frozenset({np.ndarray} | {d.type for d in _FAST_DTYPES})   # plain arrays and numpy scalars


def is_real_scalar(x: Any) -> bool:
    """Whether ``x`` is one real number: a Python ``int``/``float``, a numpy integer or floating scalar, or
    another :class:`numbers.Real` (``fractions.Fraction``). ``bool`` and ``np.bool_`` are not."""
    return isinstance(x, numbers.Real) and not isinstance(x, bool)   # np.bool_ is not a numbers.Real


def as_action_array(value: Any, name: str = "actions", shape: Sequence[int] | None = None) -> np.ndarray:
    """``value`` as a float64 array, if it holds real numbers only; else ``ValueError`` naming ``name``.

    Accepted: numpy arrays and scalars of an integer or floating dtype; Python ``int``/``float`` (and other
    :class:`numbers.Real`); rectangular (nested) lists and tuples of these; object arrays whose every
    element is one of these.

    Refused, with the offending value (and its dtype, or the element and its index): ``bool`` (Python or
    numpy, also one hidden in a list of numbers, which numpy would turn into 1.0/0.0), complex numbers (even
    with a zero imaginary part), strings and bytes (even numeric ones such as ``"0.05"``), ``None``,
    datetimes, structured arrays and other objects; ragged nesting; a masked array with masked entries (the
    mask would be dropped); numbers beyond float64's range (a Python int such as ``10**400``, a long
    double above 1.8e308), which would become infinite.

    Not checked: finiteness (NaN and ±inf pass; the caller decides: the shield records a fault, the env
    refuses them) and, unless ``shape`` is given, the shape.

    Args:
        value: the user's input.
        name: how the error messages call it, e.g. ``"swarm_comm_v0: action of robot_3"``.
        shape: the exact shape required, if any (``ValueError`` ``"{name} must have shape {shape}, got
            shape {got}"``).
    Returns:
        float64 ndarray; ``value`` itself (not a copy) when it already is one, as ``np.asarray``.

    Cost: a plain ndarray is one dtype check and ``astype(float64, copy=False)``; a list of ndarrays (the
    dict envs' stacked rows) reads each row's dtype (no loop over elements) and converts with one
    ``np.array(rows, dtype=np.float64)``. Only other input (Python numbers, lists of them, object arrays)
    looks at its elements one by one.
    """
    if type(value) is np.ndarray and value.dtype is _F64 and shape is None:
        return value                                   # the usual case, first and cheapest
    if type(value) is np.ndarray:
        out = _from_ndarray(value, name, value)
    else:
        out = _from_rows(value) if type(value) in (list, tuple) else None
        if out is None:
            out = _slow(value, name)
    if shape is not None and out.shape != (shape if type(shape) is tuple else tuple(shape)):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got shape {out.shape}")
    return out


# -- internals --------------------------------------------------------------------------------------------
def _show(value: Any, limit: int = 160) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + " …"


def _refused(name: str, what: str) -> ValueError:
    return ValueError(f"{name} must be numeric: {EXPECTED}; got {what}")


def _from_ndarray(a: np.ndarray, name: str, shown: Any) -> np.ndarray:
    kind = a.dtype.kind
    if kind in REAL_KINDS:
        if kind != "f" or a.dtype.itemsize <= 8:
            return a.astype(np.float64, copy=False)
        with np.errstate(over="ignore"):              # long double: values beyond float64's range become inf
            out = a.astype(np.float64)
            grew = np.isinf(out) & ~np.isinf(a)
            if grew.any():
                i = tuple(int(j) for j in np.argwhere(grew)[0])
                raise ValueError(f"{name} holds {a[i]!r} at index {i}, beyond float64's range, got "
                                 f"{_show(shown)}")
        return out
    if kind == "O":
        return _from_objects(a, name, shown)
    raise _refused(name, f"{_show(shown)} of dtype {a.dtype}")


def _from_rows(rows: list | tuple) -> np.ndarray | None:
    """The fast path for a list of plain numpy arrays/scalars of real dtypes; None where it does not apply
    (a subclass such as a masked array takes the slow path, which looks at it: its mask would be dropped)."""
    if not set(map(type, rows)) <= _FAST_TYPES:
        return None
    dtypes = set(map(_DTYPE, rows))
    if not dtypes or not dtypes <= _FAST_DTYPES:
        return None
    try:
        return np.array(rows, dtype=np.float64)
    except (TypeError, ValueError):     # ragged rows: the slow path names them
        return None


def _slow(value: Any, name: str) -> np.ndarray:
    if isinstance(value, np.ma.MaskedArray) and np.ma.is_masked(value):
        raise ValueError(f"{name} must not have masked entries (the mask would be dropped), got "
                         f"{_show(value)}")
    try:
        a = np.asarray(value)
    except (TypeError, ValueError, OverflowError, RuntimeError) as err:   # (a torch tensor needing grad)
        raise ValueError(f"{name} must be a rectangular (non-ragged) array of {EXPECTED}, got "
                         f"{_show(value)} ({err})") from None
    if a.dtype.kind in REAL_KINDS and isinstance(value, list | tuple):
        _refuse_hidden(value, name, value, ())   # numpy promoted any bool, and dropped any mask, inside
    return _from_ndarray(a, name, value)


def _refuse_hidden(seq: list | tuple, name: str, shown: Any, index: tuple[int, ...]) -> None:
    """Refuse what the conversion of a nested list hid: a bool among the numbers (Python, numpy, or an array
    of any library, e.g. a torch bool tensor), and a masked array's masked entries."""
    for i, x in enumerate(seq):
        at = (*index, i)
        if isinstance(x, list | tuple):
            _refuse_hidden(x, name, shown, at)
            continue
        if isinstance(x, np.ma.MaskedArray) and np.ma.is_masked(x):
            raise ValueError(f"{name} must not have masked entries (the mask would be dropped), got "
                             f"{_show(x)} at index {at} of {_show(shown)}")
        array_like = isinstance(x, np.ndarray) or hasattr(x, "__array__")
        if isinstance(x, bool | np.bool_) or (array_like and np.asarray(x).dtype.kind == "b"):
            raise _refused(name, f"{_show(x)} ({type(x).__name__}) at index {at} of {_show(shown)}")


def _from_objects(a: np.ndarray, name: str, shown: Any) -> np.ndarray:
    """An object array: every element must be a real number (a loop over the elements)."""
    out = np.empty(a.shape)
    for i, x in np.ndenumerate(a):
        if not is_real_scalar(x):
            at = f" at index {i} of {_show(shown)}" if a.ndim else ""
            raise _refused(name, f"{_show(x)} ({type(x).__name__}){at}")
        try:
            v = float(x)
        except OverflowError:
            v = None
        if v is None or (math.isinf(v) and not x == v):
            raise ValueError(f"{name} holds {_show(x)} at index {i}, beyond float64's range, got "
                             f"{_show(shown)}")
        out[i] = v
    return out


# -- arrays nobody can change ---------------------------------------------------------------------------
def immutable(a: np.ndarray) -> np.ndarray:
    """A copy of ``a`` that nobody can write to: its memory is a ``bytes`` object, so numpy refuses even
    ``a.flags.writeable = True`` (a flag that a plain read-only array lets anyone flip back). The built-in
    barriers and the envs keep their array parameters so (``center``, ``goal``, ``base_station``): the
    compiled backend reads copies of them made once (a barrier's ``radial_params``, an env's
    ``advance_params``), so an edit in place would split it from the numpy formulas silently."""
    a = np.ascontiguousarray(a)
    return np.frombuffer(a.tobytes(), dtype=a.dtype).reshape(a.shape)


def is_immutable(a) -> bool:
    """Whether ``a`` is an array made by :func:`immutable` (or a view of one): read-only all the way down to
    memory owned by ``bytes``."""
    while isinstance(a, np.ndarray):
        if a.flags.writeable:
            return False
        a = a.base
    return isinstance(a, bytes)


def read_only_view(array: np.ndarray, cached: np.ndarray | None) -> np.ndarray:
    """A read-only view of ``array``: ``cached`` if it is already one of this very array, else a new one
    (the envs hand out their poses so, one view per pose array; a view of a read-only array cannot have its
    flag set back)."""
    if cached is None or cached.base is not array:
        cached = array.view()
        cached.flags.writeable = False
    return cached
