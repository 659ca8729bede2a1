"""What the benchmarks compare against: the accelerator's vendor peak HBM bandwidth."""
from __future__ import annotations

from typing import Optional

import jax

# Peak HBM bandwidth in bytes/s by device kind (vendor figures).
HBM_BYTES_PER_S = {"H100": 3.35e12, "H200": 4.8e12, "A100": 2.0e12}


def hbm_peak() -> tuple[str, Optional[float]]:
    """``(device kind, peak bytes/s)`` of the first JAX device; None where the kind is not in the table (CPU)."""
    kind = jax.devices()[0].device_kind
    return kind, next((v for k, v in HBM_BYTES_PER_S.items() if k in kind), None)


__all__ = ["HBM_BYTES_PER_S", "hbm_peak"]
