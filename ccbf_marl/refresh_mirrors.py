"""Record the reference modules' hashes for the compiled mirror (:mod:`ccbf_marl.backend`).

    python -m ccbf_marl.refresh_mirrors          # after editing a reference and its mirror, and running
                                                 # the equality test (tests/test_backends.py)
    python -m ccbf_marl.refresh_mirrors --check  # only say whether the mirror is current
"""

from __future__ import annotations

import sys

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
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
