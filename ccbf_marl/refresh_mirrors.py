"""Record the reference modules' hashes for the compiled mirror (:mod:`ccbf_marl.backend`).

    python -m ccbf_marl.refresh_mirrors          # after editing a reference and its mirror, and running
                                                 # the equality test (tests/test_backends.py)
    python -m ccbf_marl.refresh_mirrors --check  # only say whether the mirror is current

Refreshing also deletes numba's cached builds of the package, which numba would not invalidate for an
edit of a compiled piece that another module's loop calls.
"""

from __future__ import annotations

import sys
from pathlib import Path

from ccbf_marl import backend

try:  # the env package registers its reference modules on import
    import envs.swarm_comm  # noqa: F401
except ImportError:  # pragma: no cover - the library without the env
    pass


def main(argv: list[str]) -> int:
    if argv not in ([], ["--check"]):
        print(__doc__, file=sys.stderr)
        return 2
    if argv == ["--check"]:
        stale = backend.stale_mirrors()
        print("\n".join(stale) if stale else "the compiled mirror is current")
        return 1 if stale else 0
    for module, digest in backend.refresh().items():
        print(f"{digest}  {module}")
    # numba's disk cache is keyed by the caller's source file only: a compiled loop that calls a piece
    # from another module would keep the old piece after an edit of it; drop every cached build
    root = Path(backend.__file__).resolve().parents[1]
    stale = [p for pkg in ("ccbf_marl", "envs") for p in (root / pkg).rglob("*.nb[ic]")]
    for path in stale:
        path.unlink()
    print(f"removed {len(stale)} numba cache files (they are rebuilt on first use)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
