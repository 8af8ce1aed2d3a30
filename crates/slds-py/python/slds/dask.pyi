from typing import Any, Optional, Sequence

import numpy as np

from . import FitResult, Model

def fit(
    model: Model,
    sequences: Sequence[np.ndarray],
    client: Any,
    *,
    partitions: Optional[int] = None,
    retries: int = 3,
    **options: Any,
) -> FitResult:
    """EM from `model` with the E-step on the Dask client's workers (see slds.em for options)."""
