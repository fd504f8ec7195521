"""D-FLoSP: depth probabilities lifted to voxels and fused with FLoSP features.

As ``iso/models/iso.py`` (hongxiaoy/ISO 12d30d2) and the ISO paper, Sec. 3.2.

Voxel depth probability at 2D scale s (``Pvox_s``), for every voxel v in world enumeration order::

    P_s        = AvgPool_s(P_1)                       # the paper's DownSample of the scale-1 distribution
    z_idx(v)   = idx(pix_z(v))                        # LID bin of the voxel centre's camera depth
    valid(v)   = fov(v) and 0 <= z_idx(v) < N
    Pvox_s[v]  = P_s[z_idx(v), v_pix(v) // s, u_pix(v) // s]   if valid(v) else 0

reshaped to the world grid (X, Y, Z) and reordered to the dataset's stored order (NYUv2: X, Z, Y).

Fusions (``F_s`` = MonoScene's FLoSP volume of scale s, summed over s in {1, 2, 4, 8}):

* ``fusion="official"``, single scale (default, the released code)::
      X = sum_s F_s + 100 * Pvox_1 * F_8
  (the released loop overwrites the weighted term at each scale, so only s = 8 survives);
* ``fusion="official"``, ``multi_scale=True`` (the presumably intended sum; the released code crashes)::
      X = sum_s F_s + 100 * sum_s Pvox_s * F_s
* ``fusion="paper"``, ``multi_scale=True`` (the paper's main formula)::
      X = sum_s Pvox_s * F_s
* ``fusion="paper"``, single scale (the paper's best "without multi-scale" row: one depth volume taken from
  the 1/8-scale depth map weights the *summed* FLoSP feature)::
      X = Pvox_8 * sum_s F_s
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
import torch.nn.functional as F

from occbench_baselines.iso.bins import DEFAULT_BINS, LIDBins

FUSIONS = ("official", "paper")
#: the factor of the released code's depth-weighted term
OFFICIAL_DEPTH_GAIN: float = 100.0


def downsample_depth_distribution(depth_probs: torch.Tensor, scale: int) -> torch.Tensor:
    """``AvgPool_s`` of (B, N, H, W) probabilities (stays a distribution over bins); identity for s = 1."""
    if scale == 1:
        return depth_probs
    return F.avg_pool2d(depth_probs, kernel_size=scale, stride=scale, ceil_mode=True)


def to_grid(volume: torch.Tensor, grid: Sequence[int], axis_order: str | None = None) -> torch.Tensor:
    """(B, C, V) per-voxel values -> (B, C, *grid).

    With ``axis_order=None`` the voxels are already in the grid's C order (the shared data pipeline stores
    them in the *stored* grid order) and ``grid`` is the stored shape. Otherwise they are in world
    enumeration order, ``grid`` is the world grid (X, Y, Z) and the result is permuted to ``axis_order``,
    the stored order in world letters: "xyz" (Occ-ScanNet) or "xzy" (NYUv2).
    """
    b, c = volume.shape[:2]
    vol = volume.reshape(b, c, *grid)
    if axis_order is None:
        return vol
    perm = [0, 1] + [2 + "xyz".index(a) for a in axis_order]
    return vol.permute(*perm).contiguous()


def voxel_depth_probability(depth_probs: torch.Tensor, projected_pix: torch.Tensor, fov_mask: torch.Tensor,
                            pix_z: torch.Tensor, scale: int, grid: Sequence[int], axis_order: str | None = None,
                            bins: LIDBins = DEFAULT_BINS) -> torch.Tensor:
    """``Pvox_s`` (B, 1, *stored grid) from the scale-1 distribution (see the module docstring).

    Args:
        depth_probs: (B, N, H, W) softmax over the LID bins at the network-input resolution.
        projected_pix: (B, V, 2) int (u, v) pixel of each voxel centre at that resolution.
        fov_mask: (B, V) bool, voxel inside the image and in front of the camera.
        pix_z: (B, V) camera-frame depth of each voxel centre, metres.
        grid, axis_order: see :func:`to_grid` (voxel order of the three per-voxel inputs).
    """
    probs = downsample_depth_distribution(depth_probs, scale)
    b, n_bins, h, w = probs.shape
    z_idx = bins.index(pix_z.to(torch.float64 if pix_z.dtype == torch.float64 else torch.float32))
    valid = fov_mask.bool() & (z_idx < n_bins)
    u = torch.div(projected_pix[..., 0].long(), scale, rounding_mode="floor").clamp(0, w - 1)
    v = torch.div(projected_pix[..., 1].long(), scale, rounding_mode="floor").clamp(0, h - 1)
    flat = (z_idx.clamp(max=n_bins - 1) * (h * w) + v * w + u)
    gathered = torch.gather(probs.reshape(b, -1), 1, flat)
    pvox = torch.where(valid, gathered, torch.zeros_like(gathered))
    return to_grid(pvox.unsqueeze(1), grid, axis_order)


def fuse(flosp_by_scale: Mapping[int, torch.Tensor], depth_probs: torch.Tensor, projected_pix: torch.Tensor,
         fov_mask: torch.Tensor, pix_z: torch.Tensor, grid: Sequence[int], axis_order: str | None = None,
         fusion: str = "official", multi_scale: bool = False, bins: LIDBins = DEFAULT_BINS) -> torch.Tensor:
    """The 3D UNet input X (B, C, *grid) from the FLoSP volumes and the depth distribution (module docstring).

    Args:
        flosp_by_scale: {s: (B, C, *stored grid)} MonoScene's FLoSP volume per 2D scale s (1, 2, 4, 8).
    """
    if fusion not in FUSIONS:
        raise ValueError(f"fusion={fusion!r}: choose one of {FUSIONS}")
    scales = sorted(flosp_by_scale)
    plain = sum(flosp_by_scale[s] for s in scales)

    def pvox(s: int) -> torch.Tensor:
        return voxel_depth_probability(depth_probs, projected_pix, fov_mask, pix_z, s, grid, axis_order, bins)

    coarsest = scales[-1]
    if fusion == "official":
        if multi_scale:
            weighted = sum(pvox(s) * flosp_by_scale[s] for s in scales)
        else:
            weighted = pvox(1) * flosp_by_scale[coarsest]
        return plain + OFFICIAL_DEPTH_GAIN * weighted
    if multi_scale:
        return sum(pvox(s) * flosp_by_scale[s] for s in scales)
    return pvox(coarsest) * plain


def lss_lift(features: torch.Tensor, depth_probs: torch.Tensor, cam_k: torch.Tensor, cam_pose: torch.Tensor,
             voxel_origin: torch.Tensor, world_grid: Sequence[int], axis_order: str,
             voxel_size: float = 0.08, bins: LIDBins = DEFAULT_BINS) -> torch.Tensor:
    """The "+bev-depth" ablation: LSS / BEVDepth-style lifting (outer product + voxel sum pooling).

    For each cell (i, j) of the (h, w) feature map and bin k, the frustum point at the bin centre d_k,
    ``p_cam = d_k K^-1 [(j + 0.5) W/w - 0.5, (i + 0.5) H/h - 0.5, 1]`` (the cell centre in scale-1 pixels),
    goes to the world with ``cam_pose`` (cam -> world) and to voxel ``floor((p_world - origin) / voxel_size)``;
    each voxel receives ``sum_{k,i,j} P_s[k, i, j] F_s[:, i, j]`` over the points that land in it.

    Args:
        features: (B, C, h, w) 2D features (scale s ~ H/h); depth_probs (B, N, H, W) at scale 1, average-
            pooled onto the (h, w) cells.
        cam_k: (B, 3, 3) intrinsics at scale 1; cam_pose (B, 4, 4); voxel_origin (B, 3).
    Returns: (B, C, *stored grid).
    """
    b, c, h, w = features.shape
    full_h, full_w = depth_probs.shape[-2:]
    # the distribution pooled onto the feature map's own cells (robust to odd sizes / ceil-mode encoders)
    probs = F.adaptive_avg_pool2d(depth_probs, (h, w))
    n_bins = probs.shape[1]
    feats = features
    dev, dt = feats.device, feats.dtype
    ii, jj = torch.meshgrid(torch.arange(h, device=dev, dtype=dt), torch.arange(w, device=dev, dtype=dt),
                            indexing="ij")
    # cell centre in scale-1 pixels
    pix = torch.stack([(jj + 0.5) * (full_w / w) - 0.5, (ii + 0.5) * (full_h / h) - 0.5, torch.ones_like(ii)], 0)
    centres = torch.as_tensor(bins.centres(), dtype=dt, device=dev)
    n_vox = int(torch.tensor(world_grid).prod())
    out = feats.new_zeros(b, c, n_vox)
    for bi in range(b):
        rays = torch.linalg.inv(cam_k[bi].to(dt)) @ pix.reshape(3, -1)  # (3, h*w)
        pts = rays.unsqueeze(0) * centres.view(-1, 1, 1)  # (N, 3, h*w)
        pose = cam_pose[bi].to(dt)
        world = torch.einsum("ij,njp->nip", pose[:3, :3], pts) + pose[:3, 3].view(1, 3, 1)
        idx = torch.floor((world - voxel_origin[bi].to(dt).view(1, 3, 1)) / voxel_size).long()  # (N, 3, h*w)
        inside = torch.ones_like(idx[:, 0], dtype=torch.bool)
        for axis in range(3):
            inside &= (idx[:, axis] >= 0) & (idx[:, axis] < world_grid[axis])
        flat = (idx[:, 0] * world_grid[1] + idx[:, 1]) * world_grid[2] + idx[:, 2]  # (N, h*w)
        weights = probs[bi].reshape(n_bins, -1) * inside.to(dt)  # (N, h*w)
        flat = torch.where(inside, flat, torch.zeros_like(flat))
        # per voxel: sum_k,p w[k,p] F[:, p]
        contrib = weights.unsqueeze(1) * feats[bi].reshape(1, c, -1)  # (N, C, h*w)
        out[bi].index_add_(1, flat.reshape(-1), contrib.permute(1, 0, 2).reshape(c, -1))
    return to_grid(out, world_grid, axis_order)
