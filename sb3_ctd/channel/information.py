"""Mutual information between the sender's action and what the receiver hears, from token tables.

A token table ``p(token | sender action)`` (shape ``(..., n_sender_actions, n_tokens)``) is all
the exact I(A^1; O^2) needs when the receiver's next observation depends on the sender's action
only through the token it hears. Values are in bits.
"""

from __future__ import annotations

import torch

_TINY = 1e-12


def mutual_information_torch(token_probs: torch.Tensor, policy: torch.Tensor) -> torch.Tensor:
    """I(A; O) in bits for ``p(o|a)`` of shape ``(..., A, K)`` and ``p(a)`` of shape ``(..., A)``.

    Written as ``H(O) - H(O|A)`` with a clamped log so that the gradient with respect to ``policy``
    is finite everywhere (tokens that cannot occur contribute exactly zero, value and gradient).
    """
    token_probs = token_probs.to(policy.dtype)
    marginal = torch.einsum("...a,...ao->...o", policy, token_probs)
    h_o = -(marginal * torch.log2(marginal.clamp_min(_TINY))).sum(-1)
    h_o_given_a = -(token_probs * torch.log2(token_probs.clamp_min(_TINY))).sum(-1)
    return h_o - (policy * h_o_given_a).sum(-1)
