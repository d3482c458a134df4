"""Factorised asymmetric attention: the joint masked attention as two smaller attentions.

Appendix "Asymmetric Joint Self-Attention" writes the masked joint attention over
``H = [H_s; H_a]`` equivalently in block form:

    H~_s = MHA(Q_s, K_s, V_s)                      (semantic queries: semantic keys only)
    H~_a = MHA(Q_a, [K_s; K_a], [V_s; V_a])        (action queries: semantic and action keys)

because the mask ``M`` gives semantic queries ``-inf`` on every action key. The factorised
form never builds the ``(n_s + n_a)^2`` score matrix: it costs ``n_s^2 + n_a (n_s + n_a)``
scores, and the action attention needs no mask at all under the ``paper`` variant (action
queries see every key), so it can use the fused unmasked kernel (it is also the code path of cached inference). The remaining structure of M (anchor tokens do not see future tokens; the
``parity`` variant's action rows skip future keys) is kept as a boolean sub-mask.

:func:`factorised` swaps this block forward into a ``mot.WorldActionMoT`` *on the same
weights*; the outputs equal the joint form to float rounding (``tests/test_policy_bench.py``).
"""

from __future__ import annotations

import types
from contextlib import contextmanager

import torch
import torch.nn.functional as F

from leapbot_lite.config import check


def factorised_attention(q_s, k_s, v_s, q_a, k_a, v_a, M: torch.Tensor):
    """Masked joint attention in block form.

    ``q_s, k_s, v_s (b, heads, n_s, dh)``, ``q_a, k_a, v_a (b, heads, n_a, dh)``, ``M (n_s + n_a,
    n_s + n_a)`` bool (True = may attend) whose semantic rows block every action key.
    Returns ``O_s (b, heads, n_s, dh)``, ``O_a (b, heads, n_a, dh)``.
    """
    n_s = q_s.shape[2]
    check(not bool(M[:n_s, n_s:].any()), "M", "semantic queries to see no action key",
          "an M with semantic -> action entries")
    M_ss, M_a = M[:n_s, :n_s], M[n_s:]
    O_s = F.scaled_dot_product_attention(q_s, k_s, v_s, attn_mask=None if bool(M_ss.all()) else M_ss)
    O_a = F.scaled_dot_product_attention(q_a, torch.cat([k_s, k_a], 2), torch.cat([v_s, v_a], 2),
                                         attn_mask=None if bool(M_a.all()) else M_a)
    return O_s, O_a


def factorised_block_forward(self, H_s, H_a, c_s, sel_s, c_a, angles_s, angles_a, M, C, ctx_mask):
    """``mot.blocks.MoTBlock.forward`` with :func:`factorised_attention` in place of the one
    masked attention over the concatenated sequence; every other step is the block's own."""
    m_s = self.s.modulation(c_s, sel_s)
    m_a = self.a.modulation(c_a, None)
    q_s, k_s, v_s = self.s.qkv(H_s, m_s[0], m_s[1], angles_s)
    q_a, k_a, v_a = self.a.qkv(H_a, m_a[0], m_a[1], angles_a)
    O_s, O_a = factorised_attention(q_s, k_s, v_s, q_a, k_a, v_a, M)
    H_s = self.s.after_attention(H_s, O_s, m_s[2])
    H_a = self.a.after_attention(H_a, O_a, m_a[2])
    H_s = self.s.cross(H_s, self.s.context_kv(C), ctx_mask)
    H_a = self.a.cross(H_a, self.a.context_kv(C), ctx_mask)
    H_s = self.s.feed_forward(H_s, *m_s[3:])
    H_a = self.a.feed_forward(H_a, *m_a[3:])
    return H_s, H_a


def use_factorised(mot) -> None:
    """Make every block of ``mot`` use the factorised attention (permanently, same weights)."""
    for blk in mot.blocks:
        blk.forward = types.MethodType(factorised_block_forward, blk)


def use_joint(mot) -> None:
    """Undo :func:`use_factorised`: back to the mot's joint masked attention."""
    for blk in mot.blocks:
        blk.__dict__.pop("forward", None)


@contextmanager
def factorised(mot):
    """``with factorised(model.mot): ...`` runs the factorised form, then restores the joint one."""
    use_factorised(mot)
    try:
        yield mot
    finally:
        use_joint(mot)
