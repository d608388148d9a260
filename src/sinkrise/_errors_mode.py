"""How a breakdown inside the solver stack is reported: NaN, through equinox's public switch.

diffrax, lineax and optimistix check their inputs at run time with `equinox.error_if` (for
instance lineax refuses a non-finite operand in the Newton solve of diffrax's event root-finder).
How such a check acts is set by the `EQX_ON_ERROR` environment variable, which equinox reads
once, when it is first imported. sinkrise sets it to `"nan"` on import unless the user has set it
(`os.environ.setdefault`) or equinox was imported earlier, because:

- **A breakdown is a rejected point, not a crash.** In a fit, a leapfrog, Adam or L-BFGS step into a
  region where one trajectory's solve breaks down must be a rejection (NaN potential: a divergence
  for NUTS, a skipped step for Adam, a shorter step for L-BFGS's line search). Outside fits the
  solvers already report such a trajectory as NaN depths with `solver_ok` False (as for non-finite
  inputs, `_trajectory`), and `calibrate` refuses to write a non-finite result (`FitError`).
- **Every program can be cached on disk.** In `"raise"` mode each check is a host callback, and
  JAX does not persist a program with host callbacks in its compilation cache; in `"nan"` mode
  the sensitivity grid's and the PPC plane's programs are cached too (benchmarks/log.md).
- **One mode per process.** Before, the fits switched equinox's private module variable to
  `"nan"` while tracing, and JAX's trace caches carried whichever mode a solve was first traced in
  into the other mode.

This changes equinox's behaviour for the whole process, the user's own `error_if` checks
included: it is documented in the README. To keep equinox's default, set `EQX_ON_ERROR=raise`
before starting Python (or import equinox before sinkrise); the fits then warn once
(`check_fit_error_mode`) that a breakdown would stop them.
"""

from __future__ import annotations

import os
import sys
import warnings

__all__ = ["SOLVER_ERROR_MODE", "check_fit_error_mode"]


def _mode_at_import() -> str:
    """Set `EQX_ON_ERROR` to "nan" where the user has not chosen and equinox has not read it yet;
    returns the mode equinox runs (or will run) in."""
    if "equinox" not in sys.modules:
        os.environ.setdefault("EQX_ON_ERROR", "nan")
        return os.environ["EQX_ON_ERROR"]
    # equinox read the variable when it was imported, before sinkrise: its value then (or the default)
    return os.environ.get("EQX_ON_ERROR", "raise")


SOLVER_ERROR_MODE = _mode_at_import()
_warned = False


def check_fit_error_mode() -> None:
    """Warn once per process when solver breakdowns would raise inside a fit (equinox not in its
    "nan" mode), instead of being rejected points."""
    global _warned
    if SOLVER_ERROR_MODE != "nan" and not _warned:
        _warned = True
        warnings.warn(
            f"equinox runs with EQX_ON_ERROR={SOLVER_ERROR_MODE!r} (set by you, or equinox was imported "
            "before sinkrise): a trajectory solve that breaks down during a fit will stop the fit instead "
            "of being a rejected point. Import sinkrise first, or set EQX_ON_ERROR=nan.",
            RuntimeWarning,
            stacklevel=3,
        )
