"""How well a candidate shape agrees with what a photo shows.

A photo's crop (as :func:`img2prog.data.image_batches.image_batch` and the photo path
crop it) is modelled by an orthographic (weak-perspective) camera,
:class:`ViewCamera`: a canonical voxel centre ``p`` (continuous voxel coordinates
minus ``N / 2``, axes ``(a0, a1, a2)``, a0 up) goes to the view frame ``q = R p``
(``R`` = :func:`img2prog.render.camera.view_rotation` of the azimuth and elevation:
``(camera up, toward the camera, camera right)``), then to the crop pixel
``u = cu + scale * q[2]`` (column), ``v = cv - scale * q[0]`` (row), pixel ``(u, v)``
centred on integer coordinates as in :mod:`img2prog.render.camera`; its depth (larger
= farther) is ``-q[1] / N`` world units (grid side 1).

* :func:`project`: voxels -> silhouette and depth under one camera per item (each
  voxel's whole footprint, a projected cube, is drawn; batched).
* :func:`fit_camera`: the camera under which the raw voxels' projection best matches
  the crop's silhouette (azimuth x elevation search, scale and offset from the
  bounding boxes, then local refinement).
* :func:`evidence_scores` / :func:`combined_score`: silhouette IoU, relative-depth
  error and agreement with the raw voxels of candidate shapes, and one score.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Sequence

import torch
from torch.nn import functional as F

from img2prog.core import constants as C
from img2prog.core.check import check_shape
from img2prog.core.errors import InputError, ShapeError

__all__ = ["ViewCamera", "view_rotations", "project", "fit_camera", "evidence_scores", "combined_score",
           "silhouette_iou"]

_CHUNK = 1 << 22  # (voxel, pixel offset) pairs per splatting chunk: bounds the memory
_PHASES = 8  # sub-pixel phases per axis of the footprint tables
_TIE = 1e-4  # pixels: rounding slack of the footprint test


@dataclass(frozen=True)
class ViewCamera:
    """An orthographic camera of a square crop (see the module doc).

    Attributes:
        azimuth, elevation: degrees, as :class:`img2prog.render.camera.Camera`.
        scale: crop pixels per voxel.
        cu, cv: the crop pixel (column, row) where the grid centre lands.
        size: the crop's side S.
    """

    azimuth: float
    elevation: float
    scale: float
    cu: float
    cv: float
    size: int = C.IMAGE_SIZE

    def to_dict(self) -> dict:
        return {k: (int(v) if k == "size" else float(v)) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> "ViewCamera":
        return cls(float(d["azimuth"]), float(d["elevation"]), float(d["scale"]), float(d["cu"]),
                   float(d["cv"]), int(d["size"]))


def view_rotations(azimuth: torch.Tensor, elevation: torch.Tensor) -> torch.Tensor:
    """``(K,)`` degrees -> ``(K, 3, 3)`` world -> view rotations, rows ``(up, toward the
    camera, right)``: :func:`img2prog.render.camera.view_rotation` for many cameras at once
    (float64)."""
    az, el = torch.deg2rad(azimuth.double()), torch.deg2rad(elevation.double())
    z = torch.stack([torch.sin(el), torch.cos(el) * torch.cos(az), torch.cos(el) * torch.sin(az)], -1)
    x = torch.stack([torch.zeros_like(az), -torch.sin(az), torch.cos(az)], -1)  # up x z, normalised
    y = torch.linalg.cross(z, x)
    return torch.stack([y, z, x], 1)


def _params(cameras: Sequence[ViewCamera], device) -> torch.Tensor:
    return torch.tensor([[c.azimuth, c.elevation, c.scale, c.cu, c.cv] for c in cameras], dtype=torch.float64,
                        device=device)


def _occupancy(voxels: torch.Tensor) -> torch.Tensor:
    return voxels if voxels.dtype == torch.bool else voxels >= 0.5


def _visible(occ: torch.Tensor, toward: torch.Tensor) -> torch.Tensor:
    """Occupied voxels with an exposed face turned to the camera: only those can be seen
    (a ray entering the solid crosses such a face), so the others need not be drawn.
    ``occ (B, N, N, N)`` bool, ``toward (B, 3)`` the direction to the camera."""
    exposed = torch.zeros_like(occ)
    for a in range(3):
        d = 1 + a
        nb_plus = torch.zeros_like(occ)  # the neighbour on the + side (off past the grid)
        nb_plus.narrow(d, 0, occ.shape[d] - 1).copy_(occ.narrow(d, 1, occ.shape[d] - 1))
        nb_minus = torch.zeros_like(occ)
        nb_minus.narrow(d, 1, occ.shape[d] - 1).copy_(occ.narrow(d, 0, occ.shape[d] - 1))
        s = (toward[:, a] >= 0).view(-1, 1, 1, 1)
        exposed |= ~torch.where(s, nb_plus, nb_minus)
    return occ & exposed


def project(voxels: torch.Tensor, cameras: ViewCamera | Sequence[ViewCamera], *,
            size: int | None = None) -> dict[str, torch.Tensor]:
    """Silhouette and depth of voxel shapes, one camera per item.

    ``voxels (B, N, N, N)`` bool or float (on from 0.5), index ``[a0, a1, a2]``;
    ``cameras``: one :class:`ViewCamera` (for every item) or B of them; ``size`` the crop
    side (default the cameras'). Returns ``silhouette (B, S, S) bool`` and ``depth
    (B, S, S) float32``: the nearest voxel's depth (its centre's, less half a voxel),
    0 where empty.  Each voxel covers its whole footprint (the projected cube: a
    hexagon; a pixel is on if its centre is inside, edges half-open).
    """
    check_shape(voxels, ["B", "N", "N", "N"], name="voxels")
    B, N = voxels.shape[0], voxels.shape[-1]
    cams = [cameras] * B if isinstance(cameras, ViewCamera) else list(cameras)
    if len(cams) != B:
        raise ShapeError(f"cameras: expected one per shape ({B}), got {len(cams)}")
    S = int(size if size is not None else (cams[0].size if cams else C.IMAGE_SIZE))
    dev = voxels.device
    if B == 0:
        return {"silhouette": torch.zeros(0, S, S, dtype=torch.bool, device=dev),
                "depth": torch.zeros(0, S, S, device=dev)}
    par = _params(cams, dev)
    R = view_rotations(par[:, 0], par[:, 1])  # (B, 3, 3) float64
    occ = _visible(_occupancy(voxels), R[:, 1])
    b, i, j, k = occ.nonzero(as_tuple=True)
    zbuf = torch.full((B * S * S,), math.inf, device=dev)
    if len(b):
        scale, cu, cv = par[:, 2], par[:, 3], par[:, 4]
        # the projection (pixels per voxel offset) and its footprint: a 2D zonotope with
        # one generator per voxel axis; a point x is inside iff |n_k . x| <= h_k for the
        # normal n_k of every generator g_k (h_k: the support along n_k)
        P = torch.stack([scale[:, None] * R[:, 2], -scale[:, None] * R[:, 0]], 1)  # (B, 2, 3): (u, v) rows
        g = P.transpose(1, 2)  # (B, 3, 2) generators
        glen = g.norm(dim=2, keepdim=True)  # (B, 3, 1)
        n = torch.stack([-g[..., 1], g[..., 0]], -1) / glen.clamp_min(1e-9)  # (B, 3, 2) unit normals
        # one orientation for parallel normals, so that the half-open edges below agree
        flip = (n[..., 0] < -1e-9) | ((n[..., 0].abs() <= 1e-9) & (n[..., 1] < 0))
        n = torch.where(flip[..., None], -n, n)
        h = 0.5 * torch.einsum("bkc,bjc->bkj", n, g).abs().sum(2)  # (B, 3) pixels
        h = torch.where(glen[..., 0] > 1e-9, h, torch.full_like(h, math.inf))  # an axis seen end-on: no edge
        half = 0.5 * P.abs().sum(2)  # (B, 2): footprint half-extents along u, v
        ru, rv = (int(math.ceil(float(half[:, a].max()) + 0.5)) for a in range(2))
        p = torch.stack([i, j, k], 1).double() + (0.5 - N / 2.0)
        q = torch.einsum("kij,kj->ki", R[b], p)
        uc = (cu[b] + scale[b] * q[:, 2]).float()
        vc = (cv[b] - scale[b] * q[:, 0]).float()
        dep = ((-q[:, 1] - 0.5) / N).float()
        du, dv = torch.meshgrid(torch.arange(-ru, ru + 1, device=dev), torch.arange(-rv, rv + 1, device=dev),
                                indexing="ij")
        off = torch.stack([du.reshape(-1), dv.reshape(-1)], 1)  # (O, 2) pixel offsets from the rounded centre
        # Which offsets a footprint covers depends on the camera and on the centre's
        # sub-pixel phase only: tabulate that on a Q x Q grid of phase cells, as "surely
        # in" and "maybe" (an edge passes within the cell's reach), and test exactly only
        # the (voxel, offset) pairs that are maybe in.
        Q = _PHASES
        ph = (torch.arange(Q, device=dev, dtype=torch.float64) + 0.5) / Q - 0.5
        phase = torch.stack(torch.meshgrid(ph, ph, indexing="ij"), -1).reshape(-1, 2)  # (Q*Q, 2)
        rel = off[None].double() - phase[:, None]  # (Q*Q, O, 2): pixel centre - voxel centre
        dist = torch.einsum("poc,bkc->bpok", rel, n).abs() - h[:, None, None]  # (B, Q*Q, O, 3): < 0 inside
        reach = (0.5 / Q) * n.abs().sum(2)[:, None, None] + _TIE  # how far a phase in the cell moves dist
        sure = ((dist + reach).amax(-1) < 0).flatten(0, 1)  # (B * Q * Q, O)
        maybe = ((dist - reach).amax(-1) <= 0).flatten(0, 1) & ~sure
        used = (sure | maybe).any(0)  # offsets no footprint covers are dropped
        off, sure, maybe = off[used], sure[:, used], maybe[:, used]  # (O', 2), (B * Q * Q, O') twice
        keep = (uc > -ru - 1) & (uc < S + ru) & (vc > -rv - 1) & (vc < S + rv)  # footprint may touch the crop
        b, uc, vc, dep = b[keep], uc[keep], vc[keep], dep[keep]
        bu, bv = uc.round(), vc.round()
        iu = ((uc - bu + 0.5) * Q).long().clamp_(0, Q - 1)
        iv = ((vc - bv + 0.5) * Q).long().clamp_(0, Q - 1)
        row = b * (Q * Q) + iu * Q + iv
        # a canvas with a margin that every kept footprint fits in: no bounds checks per pixel
        m = max(ru, rv) * 2 + 2
        W = S + 2 * m
        zbuf = torch.full((B, W, W), math.inf, device=dev)
        base = (b * W + bv.long() + m) * W + bu.long() + m
        oflat = off[:, 1] * W + off[:, 0]
        nf, hf, offf = n.float(), h.float(), off.float()
        step = max(1, _CHUNK // max(len(off), 1))
        for s in range(0, len(b), step):
            kk, oo = sure[row[s:s + step]].nonzero(as_tuple=True)
            ka, oa = maybe[row[s:s + step]].nonzero(as_tuple=True)
            kk, ka = kk + s, ka + s
            rel = torch.stack([bu[ka] - uc[ka], bv[ka] - vc[ka]], 1) + offf[oa]  # (A, 2)
            ba = b[ka]
            d, hb = torch.einsum("ac,akc->ak", rel, nf[ba]), hf[ba]
            # half-open, -h < d <= h (up to _TIE): a pixel centre on an edge two
            # footprints share is drawn once, never missed
            ok = ((d <= hb + _TIE) & (d > _TIE - hb)).all(1)
            kk, oo = torch.cat([kk, ka[ok]]), torch.cat([oo, oa[ok]])
            zbuf.view(-1).scatter_reduce_(0, base[kk] + oflat[oo], dep[kk], reduce="amin")
        zbuf = zbuf[:, m:m + S, m:m + S]
    else:
        zbuf = zbuf.view(B, S, S)
    sil = torch.isfinite(zbuf)
    return {"silhouette": sil, "depth": torch.where(sil, zbuf, torch.zeros_like(zbuf))}


def silhouette_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """IoU of ``(B, S, S)`` bool masks and ``(S, S)`` or ``(B, S, S)`` ones -> ``(B,)``
    (1 where both are empty)."""
    inter = (a & b).flatten(1).sum(1).float()
    union = (a | b).flatten(1).sum(1).float()
    return torch.where(union > 0, inter / union.clamp_min(1), torch.ones_like(union))


# ---------------------------------------------------------------- camera fit
def _box(mask: torch.Tensor) -> tuple[float, float, float, float] | None:
    """``(S, S)`` bool -> pixel-centre box ``(u0, v0, u1, v1)`` inclusive, or None if empty."""
    rows, cols = mask.any(1).nonzero()[:, 0], mask.any(0).nonzero()[:, 0]
    if len(rows) == 0:
        return None
    return float(cols[0]), float(rows[0]), float(cols[-1]), float(rows[-1])


def _align(centres: torch.Tensor, az: torch.Tensor, el: torch.Tensor, scale: torch.Tensor | None,
           box: tuple[float, float, float, float]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Scale (unless given) and offset of each camera ``(az, el)`` (``(K,)`` degrees)
    that align the projected bounding box of voxel ``centres (V, 3)`` (centred) with
    the silhouette's ``box``.  The scale is the ratio of the larger extents.  Returns
    ``scale, cu, cv`` ``(K,)``."""
    R = view_rotations(az, el)  # (K, 3, 3)
    q = torch.einsum("kij,vj->kvi", R, centres)  # (K, V, 3)
    hu = 0.5 * R[:, 2].abs().sum(1)  # footprint half-extents of one voxel, per unit scale
    hv = 0.5 * R[:, 0].abs().sum(1)
    u_lo, u_hi = q[..., 2].amin(1) - hu, q[..., 2].amax(1) + hu
    v_lo, v_hi = -q[..., 0].amax(1) - hv, -q[..., 0].amin(1) + hv
    u0, v0, u1, v1 = box
    if scale is None:
        # pixel-centre box extents + 1: the pixels' full width
        scale = max(u1 - u0 + 1, v1 - v0 + 1) / torch.maximum(u_hi - u_lo, v_hi - v_lo).clamp_min(1e-6)
    cu = (u0 + u1) / 2 - scale * (u_lo + u_hi) / 2
    cv = (v0 + v1) / 2 - scale * (v_lo + v_hi) / 2
    return scale, cu, cv


def _cams(par: torch.Tensor, size: int) -> list[ViewCamera]:
    return [ViewCamera(float(a), float(e), float(s), float(u), float(v), size) for a, e, s, u, v in par.tolist()]


def _ious(occ: torch.Tensor, par: torch.Tensor, sil: torch.Tensor, batch: int) -> torch.Tensor:
    S = sil.shape[-1]
    out = []
    for s in range(0, len(par), batch):
        p = par[s:s + batch]
        proj = project(occ[None].expand(len(p), -1, -1, -1), _cams(p, S), size=S)["silhouette"]
        out.append(silhouette_iou(proj, sil[None]))
    return torch.cat(out).double()


def fit_camera(raw_prob: torch.Tensor, silhouette: torch.Tensor, *, azimuths: Sequence[float] | None = None,
               elevations: Sequence[float] = C.CAMERA_FIT_ELEVATIONS_DEG, weights: Sequence[float] | None = None,
               threshold: float = 0.5, refine_steps: int = C.CAMERA_FIT_REFINE_STEPS, top: int = 3,
               batch: int = 64) -> tuple[ViewCamera, float]:
    """The camera under which the raw voxels' projection best matches a crop's silhouette.

    ``raw_prob (N, N, N)`` voxel probabilities (on from ``threshold``), ``silhouette
    (S, S)`` bool.  Tries every azimuth of ``azimuths`` (default every
    :data:`~img2prog.core.constants.CAMERA_FIT_AZIMUTH_STEP_DEG`) x ``elevations``,
    each with the scale and offset that align the projection's bounding box with the
    silhouette's, then refines the ``top`` best with ``refine_steps`` rounds of
    +-azimuth / elevation / scale / offset steps (halving each round, from half the
    azimuth spacing, 5 degrees, 4 % and 1 pixel).  ``weights``
    (prior probabilities of the azimuths) add ``CAMERA_FIT_PRIOR_WEIGHT x log(weight)``
    to the IoU they are ranked by, and views from below the horizon lose
    ``CAMERA_FIT_BELOW_PENALTY`` per degree (a silhouette alone does not tell (az, el)
    from (-az, -el) for a mirror-symmetric shape).  Returns the best camera and its
    silhouette IoU.
    """
    check_shape(raw_prob, ["N", "N", "N"], name="raw_prob")
    check_shape(silhouette, ["S", "S"], name="silhouette")
    sil = silhouette.bool()
    dev = raw_prob.device
    occ = raw_prob.bool() if raw_prob.dtype == torch.bool else raw_prob >= threshold
    box = _box(sil.cpu())
    if box is None:
        raise InputError("silhouette: expected some foreground pixels, got none")
    if not bool(occ.any()):
        raise InputError(f"raw_prob: expected some voxel with probability >= {threshold}, got none")
    N, S = occ.shape[-1], sil.shape[-1]
    step = C.CAMERA_FIT_AZIMUTH_STEP_DEG
    azs = torch.tensor(list(azimuths) if azimuths is not None else [a * step for a in range(int(round(360 / step)))],
                       dtype=torch.float64)
    if weights is not None and len(weights) != len(azs):
        raise ShapeError(f"weights: expected one per azimuth candidate ({len(azs)}), got {len(weights)}")
    prior = (C.CAMERA_FIT_PRIOR_WEIGHT * torch.log(torch.as_tensor(weights, dtype=torch.float64).clamp_min(1e-6))
             if weights is not None else torch.zeros(len(azs), dtype=torch.float64))
    els = torch.tensor(list(elevations), dtype=torch.float64)
    az = azs.repeat_interleave(len(els))
    el = els.repeat(len(azs))
    pri = prior.repeat_interleave(len(els))
    # the bounding box only needs the surface: interior voxels never bound it
    ones = torch.ones(1, 3, device=dev)
    centres = _visible(occ[None], ones)[0] | _visible(occ[None], -ones)[0]
    centres = centres.nonzero().double().cpu() + (0.5 - N / 2.0)
    sc, cu, cv = _align(centres, az, el, None, box)
    par = torch.stack([az, el, sc, cu, cv], 1)
    score = _ious(occ, par.to(dev), sil, batch).cpu() + pri - _below(el)
    order = score.argsort(descending=True)[:top]
    par, score, pri = par[order], score[order], pri[order]
    d_az, d_el, d_sc, d_px = C.CAMERA_FIT_AZIMUTH_STEP_DEG / 2, 5.0, 0.04, 1.0

    def aligned(t: torch.Tensor, ratio: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
        """``t`` with its box aligned again, keeping the scale's and offset's refinement so far."""
        t[:, 2] = ratio * _align(centres, t[:, 0], t[:, 1], None, box)[0]
        t[:, 3:] = torch.stack(_align(centres, t[:, 0], t[:, 1], t[:, 2], box)[1:], 1) + shift
        return t

    for _ in range(refine_steps):
        ratio = par[:, 2] / _align(centres, par[:, 0], par[:, 1], None, box)[0]
        shift = par[:, 3:] - torch.stack(_align(centres, par[:, 0], par[:, 1], par[:, 2], box)[1:], 1)
        trial = [par]
        for col, d in ((0, d_az), (1, d_el), (2, d_sc), (3, d_px), (4, d_px)):
            for sgn in (-1.0, 1.0):
                t = par.clone()
                if col < 2:  # a new view direction
                    t[:, col] += sgn * d
                    trial.append(aligned(t, ratio, shift))
                elif col == 2:  # a new scale, about the box's centre
                    trial.append(aligned(t, ratio * (1 + sgn * d), shift))
                else:  # a shift
                    t[:, col] += sgn * d
                    trial.append(t)
        cand = torch.stack(trial, 1)  # (top, T, 5)
        s = (_ious(occ, cand.reshape(-1, 5).to(dev), sil, batch).cpu().view(len(par), -1) + pri[:, None]
             - _below(cand[..., 1]))
        best = s.argmax(1)
        par = cand[torch.arange(len(par)), best]
        score = s[torch.arange(len(par)), best]
        d_az, d_el, d_sc, d_px = d_az / 2, d_el / 2, d_sc / 2, d_px / 2
    k = int(score.argmax())
    a, e, s_, u, v = par[k].tolist()
    cam = ViewCamera(a % 360.0, e, s_, u, v, S)
    return cam, float(score[k] - pri[k] + _below(par[k:k + 1, 1])[0])


def _below(elevation: torch.Tensor) -> torch.Tensor:
    """The camera fit's tie-break against views from below the horizon: a silhouette of
    a mirror-symmetric shape looks the same from (az, el) and (-az, -el), and photos of
    furniture are taken from above."""
    return C.CAMERA_FIT_BELOW_PENALTY * (-elevation.double()).clamp_min(0)


# ---------------------------------------------------------------- evidence
def _cell_pixels(camera: ViewCamera, N: int, device) -> tuple[torch.Tensor, torch.Tensor]:
    """Crop pixel (u, v) (rounded, long) of every voxel centre, in C order ``(N^3,)`` each."""
    R = view_rotations(torch.tensor([camera.azimuth]), torch.tensor([camera.elevation]))[0].to(device)
    ax = torch.arange(N, device=device, dtype=torch.float64) + (0.5 - N / 2.0)
    p = torch.stack(torch.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
    q = p @ R.T
    return (camera.cu + camera.scale * q[:, 2]).round().long(), (camera.cv - camera.scale * q[:, 0]).round().long()


def _shown_empty(camera: ViewCamera, silhouette: torch.Tensor, raw_prob: torch.Tensor) -> torch.Tensor:
    """``(N, N, N)`` bool: voxels the raw grid surely leaves empty and whose centre
    projects off the (slightly grown) silhouette: space the photo shows to be empty."""
    N, S = raw_prob.shape[-1], silhouette.shape[-1]
    r = C.EVIDENCE_SILHOUETTE_SLACK_PX
    grown = F.max_pool2d(silhouette[None, None].float(), 2 * r + 1, 1, r)[0, 0] > 0.5 if r > 0 else silhouette
    u, v = _cell_pixels(camera, N, raw_prob.device)
    inside = (u >= 0) & (u < S) & (v >= 0) & (v < S)
    on = torch.zeros_like(inside)
    on[inside] = grown[v[inside], u[inside]]
    return (raw_prob <= C.EVIDENCE_CONFIDENT_OFF) & ~on.view(N, N, N)


def evidence_scores(candidates: torch.Tensor, camera: ViewCamera, *, silhouette: torch.Tensor,
                    depth: torch.Tensor | None = None, raw_prob: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """How well each candidate shape agrees with a photo's crop seen by ``camera``.

    ``candidates (M, N, N, N)`` bool or float (on from 0.5), ``silhouette (S, S)`` bool,
    ``depth (S, S)`` the photo's relative depth (world units, as the sketch estimator
    gives it; 0 on the background), ``raw_prob (N, N, N)`` the raw voxel head's
    probabilities.  Returns ``(M,)`` float32 tensors:

    * ``silhouette_iou``: IoU of the candidate's projection with the silhouette;
    * ``depth_error`` (with ``depth``): mean |difference| of the relative depths over the
      pixels both silhouettes cover, each depth taken relative to its own mean there
      (:data:`~img2prog.core.constants.EVIDENCE_NO_OVERLAP_DEPTH` without such pixels);
    * ``raw_recall`` (with ``raw_prob``): the share of the confident raw voxels
      (``>= EVIDENCE_CONFIDENT_ON``) the candidate fills (1 without any);
    * ``raw_iou`` (with ``raw_prob``): IoU of the candidate with the raw grid at 0.5;
    * ``raw_violation`` (with ``raw_prob``): the share of the candidate's voxels that
      the raw grid surely leaves empty (``<= EVIDENCE_CONFIDENT_OFF``) *and* that
      project off the silhouette: space the photo shows empty.  Voxels hidden behind
      the silhouette are not punished.
    """
    check_shape(candidates, ["M", "N", "N", "N"], name="candidates")
    check_shape(silhouette, ["S", "S"], name="silhouette")
    S, N = silhouette.shape[-1], candidates.shape[-1]
    sil = silhouette.bool().to(candidates.device)
    occ = _occupancy(candidates)
    proj = project(occ, camera, size=S)
    out = {"silhouette_iou": silhouette_iou(proj["silhouette"], sil[None])}
    if depth is not None:
        check_shape(depth, [str(S), str(S)], name="depth")
        both = (proj["silhouette"] & sil[None]).float()
        cnt = both.flatten(1).sum(1)
        d_c, d_p = proj["depth"], depth.float().to(candidates.device)[None]

        def centred(d):
            return d - ((d * both).flatten(1).sum(1) / cnt.clamp_min(1))[:, None, None]

        err = ((centred(d_c) - centred(d_p)).abs() * both).flatten(1).sum(1) / cnt.clamp_min(1)
        out["depth_error"] = torch.where(cnt > 0, err, torch.full_like(err, C.EVIDENCE_NO_OVERLAP_DEPTH))
    if raw_prob is not None:
        check_shape(raw_prob, [str(N), str(N), str(N)], name="raw_prob")
        raw = raw_prob.float().to(candidates.device)
        sure = raw >= C.EVIDENCE_CONFIDENT_ON
        n_sure = int(sure.sum())
        hit = (occ & sure[None]).flatten(1).sum(1).float()
        out["raw_recall"] = hit / n_sure if n_sure else torch.ones(len(occ), device=occ.device)
        on = raw >= 0.5
        inter = (occ & on[None]).flatten(1).sum(1).float()
        out["raw_iou"] = inter / (occ | on[None]).flatten(1).sum(1).float().clamp_min(1)
        bad = (occ & _shown_empty(camera, sil, raw)[None]).flatten(1).sum(1).float()
        out["raw_violation"] = bad / occ.flatten(1).sum(1).float().clamp_min(1)
    return out


def combined_score(scores: dict[str, torch.Tensor], *, plausible: torch.Tensor | None = None) -> torch.Tensor:
    """One score per candidate (higher is better), with ``w = C.EVIDENCE_WEIGHTS``:

    ``w[silhouette_iou] * silhouette_iou + w[raw_iou] * raw_iou + w[raw_recall] * raw_recall
    - w[depth_error] * depth_error - w[raw_violation] * raw_violation
    - w[implausible] * (not plausible)``; a term whose score is missing (no depth, no
    raw voxels, no ``plausible``) counts 0.  ``plausible (M,)`` bool.
    """
    if "silhouette_iou" not in scores:
        raise InputError("scores: expected a 'silhouette_iou' entry (from evidence_scores)")
    w = C.EVIDENCE_WEIGHTS
    iou = scores["silhouette_iou"].float()
    total = w["silhouette_iou"] * iou
    for key, sign in (("raw_iou", 1.0), ("raw_recall", 1.0), ("depth_error", -1.0), ("raw_violation", -1.0)):
        if key in scores:
            total = total + sign * w[key] * scores[key].float().to(iou.device)
    if plausible is not None:
        check_shape(plausible, [str(len(iou))], name="plausible")
        total = total - w["implausible"] * (~plausible.bool().to(iou.device)).float()
    return total

