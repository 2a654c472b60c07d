"""The labeller's rule written into a :class:`~footfall.planning.foothold_cnn.FootholdNet`: a start for training.

The network's fixed features are the labeller's (the footprint's step up and down, the plane
fit's slope and roughness), and the height over the stance plane is a linear function of the
four legs' medians, which the global branch can hold exactly. :func:`labeller_net` sets:

- the global branch to the labeller's stance plane (:func:`~footfall.planning.foothold_dataset.stance_plane`:
  the least-squares plane through the four medians at the nominal footholds);
- six hidden units of the first 1 x 1 layer to ``relu(sharpness * (feature - critical value))``,
  one per rejection rule (step up, step down, slope, roughness, too high over the plane, too low
  under it), zero on every cell the labeller accepts;
- the second 1 x 1 layer to ``-penalty`` on each of them, the prior to the feasibility score
  ``F = 1 - omega d / D`` with the labeller's tie-breaks, everything times ``temperature``;
- the other hidden units keep their random start but are read with weight 0 (so they learn
  without moving the start's argmax), the learned 5 x 5 filters too; the validity head is zero.

Its argmax is then the labeller's label on every leg with a valid, stance-feasible cell (up to
float rounding at a threshold); on legs without one the labeller falls back to its best
traversability score, which this start does not hold. Training (``footfall foothold train
--init labeller``) goes on from here on the labelled data.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from .foothold_dataset import _TIE, DIST, D_NORM, HEIGHT_SCALE, NOM_COL, NOM_ROW, RES, LabelParams
from .stance import EFFICIENT, NominalStance


def labeller_net(k: int = 2, hidden: int = 12, params: LabelParams | None = None,
                 stance: NominalStance = EFFICIENT, sharpness: float = 1e3, penalty: float = 1.0,
                 temperature: float = 30.0):
    """A :class:`FootholdNet` whose argmax is the labeller's rule (see the module doc)."""
    from .foothold_cnn import N_FIXED, FootholdNet
    if hidden < 6:
        raise ValueError("the labeller's rule needs at least 6 hidden units")
    p = params or LabelParams()
    with torch.random.fork_rng():  # the spare units' random start: the same every time
        torch.manual_seed(0)
        net = FootholdNet(k, hidden)
    xy = stance.footholds()
    pinv = np.linalg.pinv(np.column_stack([np.ones(4), xy]))  # (3, 4): plane coefficients from the medians
    wg = np.zeros((12, 16))
    for leg in range(4):
        wg[3 * leg, :4] = pinv[0] + pinv[1] * xy[leg, 0] + pinv[2] * xy[leg, 1]  # height at the nominal foothold
        wg[3 * leg + 1, :4] = pinv[1] * RES * NOM_COL  # per unit of the forward cell coordinate
        wg[3 * leg + 2, :4] = pinv[2] * RES * NOM_ROW  # per unit of the lateral one
    nf = k + N_FIXED
    up, down, slope, rough, dz = k, k + 1, k + 2, k + 3, k + 4  # feature columns (FootholdNet.forward)
    rules = [(up, 1.0, p.step_crit / HEIGHT_SCALE), (down, 1.0, p.step_crit / HEIGHT_SCALE),
             (slope, 1.0, math.tan(p.slope_crit)), (rough, 1.0, p.rough_crit * 100.0),
             (dz, 1.0, p.above / HEIGHT_SCALE), (dz, -1.0, p.below / HEIGHT_SCALE)]
    w1 = np.zeros((hidden, nf))
    b1 = np.zeros(hidden)
    for m, (col, sign, crit) in enumerate(rules):
        w1[m, col] = sign * sharpness
        b1[m] = -crit * sharpness
    w2 = np.zeros(hidden)
    w2[:len(rules)] = -penalty * temperature
    prior = temperature * (1.0 - p.omega * DIST / D_NORM + _TIE).reshape(-1)
    f32 = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    n = len(rules)
    with torch.no_grad():
        net.glob.weight.copy_(f32(wg))
        net.glob.bias.zero_()
        net.mix1.weight[:n] = f32(w1[:n]).view(n, nf, 1, 1)
        net.mix1.weight[:n, :k] = 0.0  # the rules read no learned filter
        net.mix1.bias[:n] = f32(b1[:n])
        net.mix2.weight.copy_(f32(w2).view(1, hidden, 1, 1))  # spare units: read with weight 0, so they learn
        net.mix2.bias.zero_()
        net.prior.copy_(f32(np.tile(prior, (4, 1))))
        net.log_gain.zero_()
        net.aux.weight.zero_()
        net.aux.bias.zero_()
    return net.eval()
