"""`method=surprise`: single-model surprise (Achiam & Sastry 2017), the K = 1 case of AMF.

One Gaussian model trained exactly as AMF's ensemble (eq. 10 with K = 1 is their model
objective), intrinsic reward the 1-step learning progress
r = log P_φ^(l)(s'|s,a) − log P_φ^(l−1)(s'|s,a) (eq. 15 with K = 1, q = 1). With one input
every fusion is the identity, so nothing is meta-learned; the state is AMF's (its α is an
unused placeholder), and `surprise` equals `amf` with `method.num_models=1`.
"""

import dataclasses

from amf_jax.intrinsic import amf


def make(cfg, obs_size: int, action_size: int) -> dict:
    method = dataclasses.replace(cfg.method, num_models=1, fusion="mean")
    fields = amf.make(dataclasses.replace(cfg, method=method), obs_size, action_size)
    return {**fields, "learns_meta": False}
