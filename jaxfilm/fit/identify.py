"""What a fit's targets determine: the linearised log covariance of the fitted parameters
from the residuals' derivatives at the optimum (:func:`identifiability`)."""

from __future__ import annotations

import numpy as np

__all__ = ["identifiability"]


def identifiability(names, log_jacobian, noise) -> dict:
    """What the targets determine, from the residuals' derivatives at the optimum.

    names: the P fitted parameters; log_jacobian: (R, P) d residual / d log parameter; noise:
    (R,) the seed noise of each residual (standard deviation of the fit's seed mean, in log
    units). Linearised, the parameters' log covariance is ``(J^T N^-2 J)^-1``:

    * ``relative_std``: (P,) each parameter's standard deviation in log units (about its
      relative uncertainty; inf where the targets do not determine it);
    * ``correlation``: (P, P) their correlations (two near +-1 trade off: the targets fix a
      combination, not each);
    * ``sensitivity``: (P,) how far the log targets move per unit log change of each;
    * ``weakest``: (P,) the parameter combination (unit vector in log parameters) the targets
      determine least, and ``condition``, the ratio of the strongest to the weakest curvature.
    """
    J = np.asarray(log_jacobian, np.float64)
    n = np.maximum(np.asarray(noise, np.float64), 1e-12)
    A = (J / n[:, None]).T @ (J / n[:, None])
    w, V = np.linalg.eigh(A)
    ok = w > max(w.max(), 1e-300) * 1e-10
    pinv = (V[:, ok] / w[ok]) @ V[:, ok].T
    std = np.sqrt(np.maximum(np.diag(pinv), 0.0))
    if not ok.all():  # a parameter with a part in a null direction is not determined at all
        std = np.where(np.abs(V[:, ~ok]).max(axis=1) > 1e-6, np.inf, std)
    d = np.sqrt(np.maximum(np.diag(pinv), 1e-300))
    return {"names": tuple(names), "relative_std": std,
            "correlation": np.clip(pinv / np.outer(d, d), -1.0, 1.0),
            "sensitivity": np.linalg.norm(J, axis=0), "weakest": V[:, 0],
            "condition": float(w[-1] / max(w[0], 1e-300))}
