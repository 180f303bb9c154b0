"""Benchmark: the throughput table T(a,z) for the paper's 500 areas × 100 zones, per preset.

Prints the wall time of :func:`pipeline.coverage.radio.throughput_table` (best and median
of several runs) and the table's size for each radio preset.
Run: ``.venv/bin/python benchmarks/bench_radio.py``.
"""

from __future__ import annotations

import time

import numpy as np

from pipeline.coverage import radio


def main(n_areas: int = 500, n_zones: int = 100, repeats: int = 7) -> None:
    rng = np.random.default_rng(0)
    areas = rng.uniform(0, 8000, (n_areas, 2))
    zones = np.c_[rng.uniform(0, 8000, (n_zones, 2)), np.full(n_zones, 50.0)]
    for model in radio.MODELS:
        params = radio.preset(model)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            table = radio.throughput_table(areas, zones, params)
            times.append(time.perf_counter() - t0)
        print(f"{model}: {n_areas} x {n_zones} pairs -> {len(table)} rows with T > 0; "
              f"best {min(times) * 1e3:.1f} ms, median {np.median(times) * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
