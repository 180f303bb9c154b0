"""Figure: T against the UAV-to-user distance for every radio preset, 10 m .. 8 km.

One curve per preset of :data:`pipeline.coverage.radio.PRESETS` (``paper-literal``,
``m2135-umi-los``, the default, and ``a2g-urban``), each the whole chain of
:func:`pipeline.coverage.radio.throughput_at_distance_mbps` for a UAV 50 m above flat
ground; the breakpoint d'BP of M.2135 and the CQI-15 / CQI-1 radii are marked, and printed.
Writes ``docs/figures/radio_T_vs_distance.png``.
Run: ``.venv/bin/python benchmarks/plot_radio.py``.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pipeline.coverage import radio  # noqa: E402

OUT = Path(__file__).resolve().parents[1] / "docs" / "figures" / "radio_T_vs_distance.png"
H_BS_M = 50.0

LABELS = {
    "paper-literal": "paper-literal: eq. (11), 30 dBm per RB, no NF",
    "m2135-umi-los": "m2135-umi-los (default): M.2135-1 UMi LOS, 30 dBm / 100 RBs, NF 9 dB",
    "a2g-urban": "a2g-urban: Al-Hourani et al. 2014 urban, 30 dBm / 100 RBs, NF 9 dB",
}


def radii_m(d: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """The largest distance with CQI 15 and with any service (T > 0) on the grid ``d``."""
    top = float(t.max())
    r15 = float(d[t >= top - 1e-9].max()) if top >= radio.throughput_T_mbps(15) - 1e-9 else 0.0
    r1 = float(d[t > 0].max()) if (t > 0).any() else 0.0
    return r15, r1


def main() -> None:
    d = np.geomspace(10.0, 8000.0, 8000)
    fig, ax = plt.subplots(figsize=(7.5, 5.0))
    for model in radio.MODELS:
        t = radio.throughput_at_distance_mbps(d, radio.preset(model), h_bs_m=H_BS_M)
        line, = ax.step(d, t, where="post", label=LABELS[model])
        r15, r1 = radii_m(d, t)
        print(f"{model}: CQI 15 to {r15:,.0f} m, T > 0 to {r1:,.0f} m (grid of {len(d)} distances)")
    d_bp = float(radio.breakpoint_distance_m(1.8, H_BS_M, 1.5))
    ax.axvline(d_bp, color="C1", ls="--", lw=0.8)
    ax.text(d_bp * 1.04, 50, f"d'BP = {d_bp:.0f} m", fontsize=7, color="C1", rotation=90, va="center")
    ax.axvline(5000.0, color="C1", ls=":", lw=0.8)
    ax.text(5000 * 1.04, 50, "M.2135 range 5 km", fontsize=7, color="C1", rotation=90, va="center")
    ax.axvline(48.5, color="grey", ls=":", lw=1)
    ax.text(51, 3, "d ≥ 48.5 m at 50 m altitude", fontsize=7, color="grey", rotation=90, va="bottom")
    ax.set_xscale("log")
    ax.set_xlim(10, 8000)
    ax.set_ylim(0, 100)
    ax.set_xlabel("UAV-to-user 3-D distance d (m)")
    ax.set_ylabel("T (Mbit/s, 100 RBs)")
    ax.set_title("T against distance per radio preset: 1.8 GHz, h_BS 50 m, h_UE 1.5 m, noise −121.45 dBm per RB")
    ax.title.set_fontsize(8.5)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), fontsize=7.5, ncol=1, frameon=False)
    fig.tight_layout()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT, dpi=120)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
