"""Which code computes the method: the numpy reference, or its compiled mirror (numba).

The method is written once, in readable numpy (``ccbf_marl/``, ``envs/swarm_comm/``). The numba
modules (``*_kernels.py``) mirror part of it for the built-in components, and each names what it mirrors.
A run uses one of two backends, chosen explicitly:

* ``backend="numpy"``: the reference everywhere.
* ``backend="numba"``: the compiled mirror where it applies (built-in barrier, unicycle, ...); the
  reference elsewhere. Refused (``ConfigError``) where numba is missing or a mirror is stale.
* ``backend="auto"`` (the default): ``numba`` where it can run, else ``numpy``, and it says why once
  (a :class:`~ccbf_marl.errors.CCBFWarning` when the cause is a stale mirror).

The environment variable ``CCBF_BACKEND`` sets the default (CI runs the suite once with
``CCBF_BACKEND=numpy``).

**Stale mirrors.** A compiled mirror computes what its reference computed when the mirror was written.
:data:`FINGERPRINTS` records, for every reference module, a hash of its code (its AST, docstrings left
out, so comments and docs do not count), and :data:`MIRRORED` lists those modules. When a reference
module's code no longer has its recorded hash (a reader edited the reference), or any function it defines
was replaced at run time (a monkeypatch; a helper counts as much as the formulas it serves), the mirror
is stale: ``auto`` runs numpy and warns once, naming what changed; ``numba`` refuses. So an edit of the
reference always changes the run. After editing a reference *and* its mirror, run the equality test
(``tests/test_backends.py``) and record the new hashes: ``python -m ccbf_marl.refresh_mirrors``.
"""

from __future__ import annotations

import ast
import hashlib
import importlib
import importlib.util
import inspect
import math
import os
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ccbf_marl.errors import CCBFWarning, ConfigError, check_choice

BACKENDS = ("auto", "numpy", "numba")
ENV_VAR = "CCBF_BACKEND"

# The reference modules the compiled code mirrors (each compiled module's docstring names the functions it
# mirrors; every function these modules define is checked, see stale_mirrors). The env package adds its
# own (register_mirrored), so that this package imports nothing above it.
MIRRORED: list[str] = ["ccbf_marl.consensus", "ccbf_marl.safety_filter", "ccbf_marl.solvers",
                       "ccbf_marl.dynamics", "ccbf_marl.barriers.builtin", "ccbf_marl.shield_core"]


def register_mirrored(*modules: str) -> None:
    """Add reference modules of another package (the env's)."""
    MIRRORED.extend(m for m in modules if m not in MIRRORED)


from ccbf_marl.backend_fingerprints import FINGERPRINTS  # noqa: E402  (written by ccbf_marl.refresh_mirrors)


def _code_hash(source: str) -> str:
    """A hash of the code of ``source`` (a module or a function): its AST with docstrings removed."""
    tree = ast.parse(source)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef) and body
                and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return hashlib.sha256(ast.dump(tree).encode()).hexdigest()[:16]


def _module_path(module: str) -> Path:
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None:
        raise ConfigError(f"backend: reference module {module} not found")
    return Path(spec.origin)


_FILE_HASHES: dict[tuple[str, int, int], tuple[str, tuple[str, ...]]] = {}


def _defined(tree: ast.Module) -> tuple[str, ...]:
    """The functions a module's source defines: top-level ``f`` and methods ``Class.f``."""
    names = []
    for node in tree.body:
        if isinstance(node, ast.FunctionDef):
            names.append(node.name)
        elif isinstance(node, ast.ClassDef):
            names += [f"{node.name}.{m.name}" for m in node.body if isinstance(m, ast.FunctionDef)]
    return tuple(names)


def _module_code(module: str) -> tuple[str, tuple[str, ...]]:
    """A reference module's :func:`_code_hash` and the functions it defines (cached by path, size and
    modification time)."""
    path = _module_path(module)
    st = path.stat()
    key = (str(path), st.st_size, st.st_mtime_ns)
    if key not in _FILE_HASHES:
        source = path.read_text(encoding="utf-8")
        _FILE_HASHES[key] = (_code_hash(source), _defined(ast.parse(source)))
    return _FILE_HASHES[key]


def module_hash(module: str) -> str:
    """:func:`_code_hash` of a reference module's file."""
    return _module_code(module)[0]


def _function(module: str, qualname: str):
    """What ``module.qualname`` is now, as a plain function where it is one (a method's entry in its
    class, a property's getter, a static or class method unwrapped); ``None`` if it is gone."""
    obj = sys.modules.get(module) or importlib.import_module(module)
    for part in qualname.split("."):
        obj = vars(obj).get(part) if isinstance(obj, type) else getattr(obj, part, None)
        if obj is None:
            return None
    if isinstance(obj, property):
        obj = obj.fget
    return inspect.unwrap(getattr(obj, "__func__", obj))   # (through functools.wraps decorators)


def stale_mirrors() -> list[str]:
    """What makes the compiled mirror stale (module docstring), one line per cause; empty if none.

    Every function a mirrored module defines counts, not only those the mirror copies (a helper they
    call is part of what they compute): each must still be the function of that name in that file."""
    causes = []
    for module in MIRRORED:
        digest, defined = _module_code(module)
        if FINGERPRINTS.get(module) != digest:
            causes.append(f"{module} was edited since its compiled mirror was written")
            continue
        path = _module_path(module)
        for name in defined:
            fn = _function(module, name)
            code = getattr(fn, "__code__", None)
            if code is None or Path(code.co_filename) != path or fn.__qualname__ != name:
                causes.append(f"{module}.{name} was replaced at run time")
    return causes


def numba_available() -> bool:
    """Whether numba imports here."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass(frozen=True)
class Backend:
    """A resolved choice: ``name`` is what runs (``"numpy"`` or ``"numba"``), ``requested`` what was asked
    for, ``reason`` why ``auto`` chose numpy (empty otherwise)."""

    name: str
    requested: str
    reason: str = ""

    @property
    def compiled(self) -> bool:
        """Whether the compiled mirror runs (where it applies)."""
        return self.name == "numba"

    def __str__(self) -> str:
        return self.name if not self.reason else f"{self.name} ({self.reason})"


_WARNED: set[str] = set()


def resolve(backend: str | Backend | None = None) -> Backend:
    """The backend to run for ``backend`` (``None``: the ``CCBF_BACKEND`` environment variable, else
    ``"auto"``); see the module docstring."""
    if isinstance(backend, Backend):
        return backend
    requested = os.environ.get(ENV_VAR, "auto") if backend is None else backend
    where = f" (from ${ENV_VAR})" if backend is None else ""
    check_choice(f"backend{where}", requested, BACKENDS)
    if requested == "numpy":
        return Backend("numpy", requested)
    if not numba_available():
        if requested == "numba":
            raise ConfigError("backend='numba' needs numba, which does not import here: "
                              "pip install 'ccbf-marl[fast]', or use backend='numpy'")
        return Backend("numpy", requested, "auto: numba is not installed")
    stale = stale_mirrors()
    if stale:
        why = "; ".join(stale)
        if requested == "numba":
            raise ConfigError(f"backend='numba': the compiled mirror is stale ({why}), so it would not "
                              "compute what the reference computes. Use backend='numpy' (or 'auto'), or "
                              "update the mirror and run python -m ccbf_marl.refresh_mirrors (CONTRIBUTING).")
        if why not in _WARNED:
            _WARNED.add(why)
            warnings.warn(f"backend='auto' runs numpy: {why}, so its compiled mirror would not compute what "
                          "the reference computes now (ccbf_marl.backend).", CCBFWarning, stacklevel=3)
        return Backend("numpy", requested, "auto: the compiled mirror is stale")
    return Backend("numba", requested)


def refresh(path: Path | None = None) -> dict[str, str]:
    """Record the reference modules' current hashes in ``backend_fingerprints.py``."""
    hashes = {m: module_hash(m) for m in MIRRORED}
    path = path or Path(__file__).with_name("backend_fingerprints.py")
    lines = ['"""Hashes of the reference modules the compiled mirror was written for (ccbf_marl.backend).',
             "", "Written by ``python -m ccbf_marl.refresh_mirrors``; do not edit by hand.", '"""', "",
             "FINGERPRINTS = {"]
    lines += [f'    "{m}": "{h}",' for m, h in hashes.items()]
    lines += ["}", ""]
    path.write_text("\n".join(lines), encoding="utf-8")
    return hashes


# -- where the compiled filter applies: a barrier's own formulas are the kernel's ---------------------
def formulas_match(params, phi, outer) -> bool:
    """Whether the compiled filter's φ and Φ for ``params`` (``kernels._phi_k``, ``_outer_k``) are those
    of ``phi`` (states ``(m, 3)`` → ``(m, 1, 1)``) and ``outer`` (``(m, 1, 1)`` → ``(m, 1)``), a barrier
    object's own.

    Checked on a fixed battery: positions uniform in the disc of 3 radii about the centre, on the circle
    itself, and far away; values of ``c`` of both signs at the scales ``n·y`` takes. Equal to the rounding
    (numpy's ``exp`` may differ from libm's by an ulp): a barrier whose formulas differ (a subclass that
    declares the closed form but changes φ, parameters edited after construction) fails by far more.
    """
    rng = np.random.default_rng(0)
    p = params[0]                            # (a builtin.RADIAL_PARAMS record)
    r = math.sqrt(p["r2"])
    ang = rng.uniform(-math.pi, math.pi, 320)
    rad = np.concatenate([3.0 * r * np.sqrt(rng.uniform(0.0, 1.0, 192)), np.full(64, r),
                          rng.uniform(10.0, 1e3, 64) * r])
    xs = np.column_stack([p["ox"] + rad * np.cos(ang), p["oy"] + rad * np.sin(ang), ang])
    c = np.concatenate([rng.uniform(-30.0, 1.0, 128), rng.uniform(-1.0, 1.0, 64) * p["r2"] * 100.0])
    try:
        b_phi = np.asarray(phi(xs), dtype=np.float64).reshape(len(xs))
        b_out = np.asarray(outer(c[:, None, None]), dtype=np.float64).reshape(len(c))
    except (ValueError, TypeError):          # a shape other than one scalar term: not this kernel's barrier
        return False
    from ccbf_marl import kernels

    k_phi = np.array([kernels._phi_k(float(x), float(y), params) for x, y in xs[:, :2]])
    k_out = np.array([kernels._outer_k(float(v), params)[0] for v in c])
    eps = float(np.finfo(np.float64).eps)

    def close(a, b):
        return bool(np.all(np.abs(a - b) <= 8.0 * eps * (np.abs(a) + np.abs(b)) + 1e-300))

    return close(k_phi, b_phi) and close(k_out, b_out)
