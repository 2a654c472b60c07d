"""The foothold selectors by name: the self-labelling heuristic or the CNN trained on its labels."""
from __future__ import annotations

from .foothold_dataset import HeuristicFootholdSelector


def make_selector(kind: str = "cnn", checkpoint=None):
    """``"heuristic"`` or ``"cnn"`` (the shipped checkpoint unless ``checkpoint`` names one)."""
    k = str(kind).lower()
    if k == "heuristic":
        return HeuristicFootholdSelector()
    if k == "cnn":
        from .foothold_cnn import CnnFootholdSelector  # torch: only when asked for
        return CnnFootholdSelector.load(checkpoint)
    raise ValueError(f"unknown foothold selector '{kind}'; valid: cnn, heuristic")
