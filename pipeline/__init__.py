"""uavcover: reproducible scenario datasets for UAV cellular coverage over a disaster area.

The stages are plain functions in this package's modules (``hazard``, ``population``,
``roads``, ``demand``, ``queue_sim``, ``matsim``, ``areas``, ``zones``, ``radio``,
``planning``, ``publish``); orchestration lives in ``flows``, the dataset contract in
``schemas``.
"""

__version__ = "0.1.0"
