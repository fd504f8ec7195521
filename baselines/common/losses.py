"""MonoScene's losses, value for value on the official golden logits, with guards.

As ``monoscene/loss/ssc_loss.py`` and ``CRP_loss.py`` (astra-vision/MonoScene f52bbb1).

Notation: p = softmax(ssc_logit) over classes; t = target; m = (t != 255), pooled over the whole batch.
BCE(x, 1) = -log(x) with the log clamped at -100 (as ``F.binary_cross_entropy``).

Guards (the official code gives NaN or inf: ISO issue #10, MonoScene issue #95, the relation weight without ε): a term
whose denominator is 0 is left out (geo_scal on a batch with no occupied voxel keeps only its defined terms), the
frustum loss is 0 when no frustum qualifies, and the relation ``pos_weight`` is ``#neg / max(#pos, 1)`` (exactly the
official value whenever a relation has a positive; a relation with none has no positive term for the weight to scale).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F

from occbench.labels import CE_CLASS_WEIGHTS

IGNORE = 255


def _bce_one(x: torch.Tensor) -> torch.Tensor:
    return F.binary_cross_entropy(x, torch.ones_like(x))


def ce_ssc_loss(ssc_logit: torch.Tensor, target: torch.Tensor,
                class_weights: Sequence[float] = CE_CLASS_WEIGHTS) -> torch.Tensor:
    """Class-weighted CE, 255 ignored, ``sum(w_y * l) / sum(w_y)`` (``CrossEntropyLoss(weight, 255)``)."""
    w = torch.as_tensor(class_weights, dtype=ssc_logit.dtype, device=ssc_logit.device)
    if not bool((target != IGNORE).any()):
        return ssc_logit.sum() * 0.0
    return F.cross_entropy(ssc_logit, target.long(), weight=w, ignore_index=IGNORE)


def sem_scal_loss(ssc_logit: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Semantic scene-class affinity: mean over classes c present in the masked GT of
    ``BCE(P_c) + BCE(R_c) + BCE(S_c)`` with ``P_c = sum(p_c [t=c]) / sum(p_c)``,
    ``R_c = sum(p_c [t=c]) / sum([t=c])``, ``S_c = sum((1-p_c)(1-[t=c])) / sum(1-[t=c])``; each term only
    when its denominator is > 0 (as the official loop). Computed for all classes at once.
    """
    n_classes = ssc_logit.shape[1]
    prob = F.softmax(ssc_logit, dim=1).transpose(0, 1).reshape(n_classes, -1)  # (C, B*N)
    mask = (target != IGNORE).reshape(-1)
    p = prob[:, mask]  # (C, M)
    t = target.reshape(-1)[mask].long()
    is_c = F.one_hot(t, n_classes).T.to(p.dtype)  # (C, M)
    inter = (p * is_c).sum(1)
    p_sum = p.sum(1)
    n_c = is_c.sum(1)
    n_not = is_c.shape[1] - n_c
    spec_num = ((1 - p) * (1 - is_c)).sum(1)
    present = n_c > 0
    if not bool(present.any()):
        return ssc_logit.sum() * 0.0

    def bce_where(ratio: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
        # -log(x) clamped at 100 as F.binary_cross_entropy; the ratio is replaced by 1 where not defined
        safe = torch.where(ok, ratio, torch.ones_like(ratio))
        return torch.where(ok, -torch.log(safe).clamp(max=100.0), torch.zeros_like(ratio))

    one = torch.ones_like(p_sum)
    loss = (bce_where(inter / torch.where(p_sum > 0, p_sum, one), present & (p_sum > 0))
            + bce_where(inter / torch.where(present, n_c, one), present)
            + bce_where(spec_num / torch.where(n_not > 0, n_not, one), present & (n_not > 0)))
    return loss.sum() / present.sum()


def geo_scal_loss(ssc_logit: torch.Tensor, target: torch.Tensor, empty_id: int = 0) -> torch.Tensor:
    """Geometric scene-class affinity: with q = 1 - p_empty and y = [t != empty] over masked voxels,
    ``BCE(sum(q y)/sum(q)) + BCE(sum(q y)/sum(y)) + BCE(sum(p_empty (1-y))/sum(1-y))``; terms with a zero
    denominator are left out, and so are precision and recall when no voxel is occupied (the official
    code returns NaN there, ISO#10).
    """
    prob = F.softmax(ssc_logit, dim=1)
    mask = target != IGNORE
    p_empty = prob[:, empty_id][mask]
    q = 1 - p_empty
    y = (target[mask] != empty_id).to(q.dtype)
    inter = (q * y).sum()
    loss = ssc_logit.sum() * 0.0
    if y.sum() > 0:  # no occupied voxel: precision and recall are undefined (the intersection is 0)
        if q.sum() > 0:
            loss = loss + _bce_one(inter / q.sum())
        loss = loss + _bce_one(inter / y.sum())
    if (1 - y).sum() > 0:
        loss = loss + _bce_one((p_empty * (1 - y)).sum() / (1 - y).sum())
    return loss


def relation_loss(p_logits: torch.Tensor, cp_matrix: torch.Tensor) -> torch.Tensor:
    """CRP relation loss: ``BCEWithLogits(pos_weight_r = #neg_r / max(#pos_r, 1))``, mean over all entries.

    Args:
        p_logits: (B, R, M, N) from the CRP.
        cp_matrix: (B, R, N, M) uint8 labels.
    """
    b, r = p_logits.shape[:2]
    logits = p_logits.permute(0, 1, 3, 2).reshape(b, r, -1).permute(1, 0, 2).reshape(r, -1).T  # (B*N*M, R)
    labels = cp_matrix.reshape(b, r, -1).permute(1, 0, 2).reshape(r, -1).T.to(logits.dtype)
    n_pos = labels.sum(0)
    n_neg = (labels == 0).sum(0).to(logits.dtype)
    pos_weight = n_neg / n_pos.clamp(min=1)
    return F.binary_cross_entropy_with_logits(logits, labels, pos_weight=pos_weight)


def frustum_proportion_loss(ssc_logit: torch.Tensor, frustum_index: torch.Tensor,
                            frustum_dists: torch.Tensor) -> torch.Tensor:
    """Frustum proportion loss (frustum_size 8): mean over qualifying frustums k of
    ``sum_{c: tgt_c > 0} tgt_c (log tgt_c - log pred_c)``, with ``tgt = cnt_k / sum cnt_k`` (batch-summed
    GT histogram) and ``pred = prob_k / sum prob_k`` (batch-summed softmax inside the frustum); a frustum
    qualifies when both sums are > 0. 0 when none qualifies.

    Args:
        ssc_logit: (B, C, *grid).
        frustum_index: (B, *grid) int, frustum id of each voxel or -1 (the official masks as one index).
        frustum_dists: (B, K, C) GT histograms.
    """
    b, c = ssc_logit.shape[:2]
    k = frustum_dists.shape[1]
    prob = F.softmax(ssc_logit, dim=1).reshape(b, c, -1)
    idx = frustum_index.reshape(b, -1).long()
    valid = idx >= 0
    flat = idx.clamp(min=0)  # frustum k of every sample adds into the same bin (batch-summed)
    contrib = prob * valid[:, None, :].to(prob.dtype)
    cum = prob.new_zeros(c, k)
    cum.index_add_(1, flat.reshape(-1), contrib.permute(1, 0, 2).reshape(c, -1))
    cum = cum.T  # (K, C)
    cnt = frustum_dists.sum(0).to(prob.dtype)  # (K, C)
    total_prob = cum.sum(1)
    total_cnt = cnt.sum(1)
    ok = (total_prob > 0) & (total_cnt > 0)
    if not bool(ok.any()):
        return ssc_logit.sum() * 0.0
    tgt = cnt[ok] / total_cnt[ok, None]
    pred = cum[ok] / total_prob[ok, None]
    present = tgt > 0
    safe_tgt = torch.where(present, tgt, torch.ones_like(tgt))
    safe_pred = torch.where(present, pred, torch.ones_like(pred))
    kl = torch.where(present, tgt * (torch.log(safe_tgt) - torch.log(safe_pred)), torch.zeros_like(tgt))
    return kl.sum(1).mean()


def monoscene_losses(outputs: dict[str, torch.Tensor], batch: dict, *, with_frustum: bool = True,
                     class_weights: Sequence[float] = CE_CLASS_WEIGHTS) -> dict[str, torch.Tensor]:
    """Every MonoScene term (each weight 1) as a dict; ``total`` is their sum.

    Uses ``outputs["ssc_logit"]``, ``outputs["P_logits"]`` (when the CRP ran) and the batch keys
    ``target``, ``cp_matrix``, ``frustum_index``, ``frustum_dists``.
    """
    logit = outputs["ssc_logit"]
    target = batch["target"]
    terms = {"ce_ssc": ce_ssc_loss(logit, target, class_weights),
             "sem_scal": sem_scal_loss(logit, target),
             "geo_scal": geo_scal_loss(logit, target)}
    if "P_logits" in outputs and batch.get("cp_matrix") is not None:
        terms["relation"] = relation_loss(outputs["P_logits"], batch["cp_matrix"])
    if with_frustum and batch.get("frustum_index") is not None:
        terms["frustum"] = frustum_proportion_loss(logit, batch["frustum_index"], batch["frustum_dists"])
    terms["total"] = sum(terms.values())  # type: ignore[assignment]
    return terms
