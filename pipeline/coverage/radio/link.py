"""The link budget: SNR of one resource block from the power, the path loss and the noise.

SNR (dB) = P_tx + per-RB term - PL - (N + NF): the transmit power per resource block
(``tx_power_per_rb_dbm``), minus the path loss, minus the thermal noise of one block and
the receiver's noise figure.  No interference: the paper's spectrum-share constraints
(6)-(7) keep the UAVs on disjoint resources.
"""

from __future__ import annotations

import numpy as np

from pipeline.coverage.radio.parameters import shared_power_offset_db

__all__ = ["shared_power_offset_db", "snr_db"]


def snr_db(
    tx_power_dbm,
    path_loss_db,
    noise_dbm,
    *,
    per_rb_power_db: float = 0.0,
    noise_figure_db: float = 0.0,
) -> np.ndarray:
    """SNR in dB = P_tx + per-RB term - PL - (noise + noise figure).

    The paper: P_tx = 30 dBm, noise = -121.45 dBm (the thermal noise of one 180 kHz
    resource block, -174 dBm/Hz + 10 log10(180 kHz)), no interference.  ``per_rb_power_db``
    is 0 when the transmit power is read as per resource block (the paper's reading) and
    -10 log10(N) (:func:`shared_power_offset_db`) when it is shared by the carrier's N
    RBs; ``noise_figure_db`` is the receiver noise figure.  +inf path loss gives -inf.
    """
    pl = np.asarray(path_loss_db, dtype=np.float64)
    return np.asarray(
        tx_power_dbm + per_rb_power_db - pl - (noise_dbm + noise_figure_db), dtype=np.float64
    )
