"""A differentiable soft silhouette (and depth) renderer for triangle meshes, on the CPU, in torch.

Why hand-written: pytorch3d has no CPU wheel for this platform and nvdiffrast needs CUDA, so the CHORE
fitter and the PHOSA-style baseline share this small renderer instead.

Method (SoftRas, Liu et al. 2019): every triangle j covers a pixel p with the soft probability
D_j(p) = sigmoid(δ_j(p) · d_j(p)² / σ²), where d_j is the 2D distance from the pixel centre to the
triangle's boundary in render pixels and δ_j = +1 inside the triangle, −1 outside. The silhouette is the
probabilistic union 1 − Π_j (1 − D_j) = 1 − exp(−Σ_j softplus(δ_j d_j² / σ²)), accumulated in log space.
A pixel further than 3σ from a triangle gets less than 1e-4 from it, so only the pixels inside each
triangle's screen bounding box grown by that radius are visited (face culling): the work scales with the
covered area, not with faces × pixels.

Rendering happens inside a region-of-interest box of the image (:class:`RenderBox`, image pixels) at a
chosen resolution; the camera is the view's (3, 3) intrinsics K (OpenCV convention: x right, y down,
z forward, metres). Triangles with a vertex nearer than ``near`` (metres along z) are dropped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from chore_eval.geometry.masks import mask_box

#: Contributions below exp(−CUTOFF) are skipped: a pixel further than σ·sqrt(CUTOFF) from a triangle.
CUTOFF = 9.2


@dataclass(frozen=True)
class RenderBox:
    """A region of interest: image pixels [x, x + width) × [y, y + height), rendered at
    out_width × out_height.

    Render pixel (row r, column c) has its centre at image coordinates
    u = x − 0.5 + (c + 0.5)·width/out_width, v = y − 0.5 + (r + 0.5)·height/out_height (OpenCV resize).
    """

    x: int
    y: int
    width: int
    height: int
    out_width: int
    out_height: int

    def __post_init__(self) -> None:
        if min(self.width, self.height, self.out_width, self.out_height) <= 0:
            raise ValueError(f"render box needs positive sizes, got {self}")

    @classmethod
    def around(cls, bbox: tuple[float, float, float, float], expand: float = 1.2, resolution: int = 256,
               min_side: int = 8) -> RenderBox:
        """A square box centred on ``bbox`` = (u0, v0, u1, v1) image pixels, its side ``expand`` × the
        longer bbox side, rendered at ``resolution`` × ``resolution`` pixels."""
        u0, v0, u1, v1 = (float(b) for b in bbox)
        side = max(int(math.ceil(expand * max(u1 - u0, v1 - v0))), min_side)
        cx, cy = 0.5 * (u0 + u1), 0.5 * (v0 + v1)
        x, y = int(round(cx - side / 2)), int(round(cy - side / 2))
        return cls(x, y, side, side, resolution, resolution)

    def grid_intrinsics(self, K: np.ndarray) -> np.ndarray:
        """(3, 3) intrinsics that project camera-frame points straight to render-grid pixels."""
        K = np.asarray(K, dtype=np.float64)
        sx, sy = self.out_width / self.width, self.out_height / self.height
        out = K.copy()
        out[0] = K[0] * sx
        out[1] = K[1] * sy
        out[0, 2] = (K[0, 2] - self.x + 0.5) * sx - 0.5
        out[1, 2] = (K[1, 2] - self.y + 0.5) * sy - 0.5
        return out

    def crop(self, image: np.ndarray) -> np.ndarray:
        """The box's part of an (H, W) mask or image, zero-padded outside the image and area-resampled to
        (out_height, out_width) float32 (a bool mask becomes coverage fractions in [0, 1])."""
        image = np.asarray(image)
        if image.ndim != 2:
            raise ValueError(f"crop expects an (H, W) array, got shape {image.shape}")
        src = image.astype(np.float32)
        H, W = src.shape
        out = np.zeros((self.height, self.width), dtype=np.float32)
        xa, ya = max(self.x, 0), max(self.y, 0)
        xb, yb = min(self.x + self.width, W), min(self.y + self.height, H)
        if xa < xb and ya < yb:
            out[ya - self.y:yb - self.y, xa - self.x:xb - self.x] = src[ya:yb, xa:xb]
        if (self.out_width, self.out_height) == (self.width, self.height):
            return out
        return cv2.resize(out, (self.out_width, self.out_height), interpolation=cv2.INTER_AREA)


def _project_to_grid(vertices: torch.Tensor, K: np.ndarray | torch.Tensor, box: RenderBox, near: float
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, V, 2) render-grid pixel coordinates and (B, V) depths (clamped at ``near`` for the division)."""
    Kg = torch.as_tensor(box.grid_intrinsics(np.asarray(K, dtype=np.float64)), dtype=vertices.dtype)
    z = vertices[..., 2]
    zc = z.clamp(min=near)
    uv = vertices[..., :2] / zc[..., None] * torch.stack([Kg[0, 0], Kg[1, 1]]) + torch.stack(
        [Kg[0, 2], Kg[1, 2]])
    return uv, z


@dataclass
class _Pairs:
    """(triangle, pixel) pairs to evaluate: flat triangle ids into (B·F), flat pixel ids into (B·H·W)."""

    tri: torch.Tensor  # (P,) long
    pixel: torch.Tensor  # (P,) long
    px: torch.Tensor  # (P, 2) float pixel centre in grid coordinates


def _enumerate_pairs(tri_uv: torch.Tensor, valid: torch.Tensor, box: RenderBox, radius: float) -> _Pairs:
    """All (triangle, pixel) pairs with the pixel centre inside the triangle's bbox grown by ``radius``.

    ``tri_uv`` is (B, F, 3, 2) grid coordinates, ``valid`` (B, F) bool. No gradient flows through here.
    """
    B, F = valid.shape
    W, H = box.out_width, box.out_height
    with torch.no_grad():
        t = tri_uv.detach().reshape(B * F, 3, 2)
        lo = torch.ceil(t.amin(dim=1) - radius).clamp(min=0)
        hi = torch.floor(t.amax(dim=1) + radius)
        hi[:, 0] = hi[:, 0].clamp(max=W - 1)
        hi[:, 1] = hi[:, 1].clamp(max=H - 1)
        size = (hi - lo + 1).clamp(min=0)
        size = torch.nan_to_num(size, nan=0.0)
        size[~valid.reshape(-1)] = 0
        size = size.long()
        lo = torch.nan_to_num(lo, nan=0.0).long()
        counts = size[:, 0] * size[:, 1]
        tri = torch.repeat_interleave(torch.arange(B * F), counts)
        starts = torch.cumsum(counts, 0) - counts
        offset = torch.arange(int(counts.sum())) - starts[tri]
        wx = size[tri, 0]
        col = lo[tri, 0] + offset % wx
        row = lo[tri, 1] + offset // wx
        batch = tri // F
        pixel = (batch * H + row) * W + col
        px = torch.stack([col, row], dim=1).to(tri_uv.dtype)
    return _Pairs(tri, pixel, px)


def _cross2(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _segment_d2(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    ab = b - a
    ap = p - a
    t = ((ap * ab).sum(-1) / ((ab * ab).sum(-1) + 1e-12)).clamp(0.0, 1.0)
    diff = ap - t[..., None] * ab
    return (diff * diff).sum(-1)


def _signed_scaled_d2(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor, c: torch.Tensor, sigma: float
                      ) -> torch.Tensor:
    """δ·d²/σ² for pixel centres p and triangles (a, b, c), all (..., 2), by plain autograd-able ops."""
    d2 = torch.minimum(torch.minimum(_segment_d2(p, a, b), _segment_d2(p, b, c)), _segment_d2(p, c, a))
    e0, e1, e2 = _cross2(b - a, p - a), _cross2(c - b, p - b), _cross2(a - c, p - c)
    inside = ((e0 > 0) & (e1 > 0) & (e2 > 0)) | ((e0 < 0) & (e1 < 0) & (e2 < 0))
    return torch.where(inside, d2, -d2) / (sigma * sigma)


def _prepare(vertices: torch.Tensor, faces: torch.Tensor | np.ndarray, K, box: RenderBox, near: float,
             cull_backfaces: bool):
    if vertices.ndim == 2:
        vertices = vertices[None]
    if vertices.ndim != 3 or vertices.shape[-1] != 3:
        raise ValueError(f"vertices must be (V, 3) or (B, V, 3), got {tuple(vertices.shape)}")
    faces = torch.as_tensor(np.asarray(faces), dtype=torch.long)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must be (F, 3), got {tuple(faces.shape)}")
    if faces.numel() and (faces.min() < 0 or faces.max() >= vertices.shape[1]):
        raise ValueError(f"faces index vertices outside 0..{vertices.shape[1] - 1}")
    uv, z = _project_to_grid(vertices, K, box, near)
    tri_uv = uv[:, faces]  # (B, F, 3, 2)
    valid = (z[:, faces] > near).all(dim=-1).detach()
    if cull_backfaces:
        with torch.no_grad():
            v = vertices.detach()[:, faces]  # (B, F, 3, 3)
            normal = torch.linalg.cross(v[:, :, 1] - v[:, :, 0], v[:, :, 2] - v[:, :, 0])
            valid &= (normal * v[:, :, 0]).sum(-1) < 0  # faces whose outward normal points to the camera
    return vertices, faces, tri_uv, z, valid


class _SoftCoverage(torch.autograd.Function):
    """S(pixel) = Σ_j softplus(δ_j d_j² / σ²) over the culled (triangle, pixel) pairs, with a hand-written
    backward: by the envelope theorem only the nearest edge (a, b) and its closest-point parameter t enter,
    ∂d²/∂a = −2(1 − t)(p − q), ∂d²/∂b = −2t(p − q), q = a + t(b − a). This keeps the per-pair work to a
    few fused passes instead of autograd's dozens of saved intermediates."""

    @staticmethod
    def forward(ctx, tri_uv: torch.Tensor, tri: torch.Tensor, pixel: torch.Tensor, px: torch.Tensor,
                num_pixels: int, sigma: float) -> torch.Tensor:
        flat = tri_uv.reshape(-1, 3, 2)
        corners = flat[tri]  # (P, 3, 2)
        pxx, pxy = px[:, 0], px[:, 1]
        best_d2 = best_dx = best_dy = best_t = None
        best_k = None
        signs = []
        for k in range(3):
            a = corners[:, k]
            b = corners[:, (k + 1) % 3]
            abx, aby = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
            apx, apy = pxx - a[:, 0], pxy - a[:, 1]
            signs.append(abx * apy - aby * apx)
            t = ((apx * abx + apy * aby) / (abx * abx + aby * aby + 1e-12)).clamp_(0.0, 1.0)
            dx = apx - t * abx
            dy = apy - t * aby
            d2 = dx * dx + dy * dy
            if best_d2 is None:
                best_d2, best_dx, best_dy, best_t = d2, dx, dy, t
                best_k = torch.zeros(len(tri), dtype=torch.uint8)
            else:
                closer = d2 < best_d2
                best_d2 = torch.where(closer, d2, best_d2)
                best_dx = torch.where(closer, dx, best_dx)
                best_dy = torch.where(closer, dy, best_dy)
                best_t = torch.where(closer, t, best_t)
                best_k = torch.where(closer, k, best_k)
        # Inside when the three edge functions share a sign (either winding).
        e0, e1, e2 = signs
        inside = ((e0 > 0) & (e1 > 0) & (e2 > 0)) | ((e0 < 0) & (e1 < 0) & (e2 < 0))
        delta = torch.where(inside, 1.0 / (sigma * sigma), -1.0 / (sigma * sigma)).to(best_d2.dtype)
        s = delta * best_d2
        S = torch.zeros(num_pixels, dtype=tri_uv.dtype).index_add_(0, pixel, torch.nn.functional.softplus(s))
        ctx.save_for_backward(tri, pixel, s, delta, best_dx, best_dy, best_t, best_k)
        ctx.tri_shape = tri_uv.shape
        return S

    @staticmethod
    def backward(ctx, grad_S: torch.Tensor):
        tri, pixel, s, delta, dx, dy, t, k = ctx.saved_tensors
        coef = grad_S[pixel] * torch.sigmoid(s) * delta * -2.0
        ca = coef * (1.0 - t)
        cb = coef * t
        grad = torch.zeros(ctx.tri_shape, dtype=grad_S.dtype)
        flat = grad.view(-1, 2)  # (B·F·3, 2) corner rows
        k = k.long()
        ia = tri * 3 + k
        ib = tri * 3 + (k + 1) % 3
        flat.index_add_(0, ia, torch.stack([ca * dx, ca * dy], dim=1))
        flat.index_add_(0, ib, torch.stack([cb * dx, cb * dy], dim=1))
        return grad, None, None, None, None, None


def render_silhouette(vertices: torch.Tensor, faces: torch.Tensor | np.ndarray, K: np.ndarray | torch.Tensor,
                      box: RenderBox, sigma: float = 1.0, near: float = 0.05,
                      cull_backfaces: bool = False) -> torch.Tensor:
    """Soft silhouette of a mesh in the render box, differentiable with respect to the vertices.

    vertices: (V, 3) or (B, V, 3) camera-frame points in metres (a batch shares ``faces``).
    faces: (F, 3) vertex indices. K: (3, 3) intrinsics of the full image. sigma: blur in render pixels
    (smaller is sharper; 0.3 is nearly a hard mask, 1 to 2 gives wide gradients). cull_backfaces skips
    triangles facing away (about twice as fast; only for closed meshes wound consistently outward).
    Returns (H, W) or (B, H, W) coverage in [0, 1], H = box.out_height, W = box.out_width.
    """
    batched = vertices.ndim == 3
    vertices, faces, tri_uv, _, valid = _prepare(vertices, faces, K, box, near, cull_backfaces)
    B, F = valid.shape
    H, W = box.out_height, box.out_width
    pairs = _enumerate_pairs(tri_uv, valid, box, sigma * math.sqrt(CUTOFF))
    S = _SoftCoverage.apply(tri_uv, pairs.tri, pairs.pixel, pairs.px, B * H * W, float(sigma))
    sil = (1.0 - torch.exp(-S)).reshape(B, H, W)
    return sil if batched else sil[0]


def render_silhouette_dense(vertices: torch.Tensor, faces: torch.Tensor | np.ndarray,
                            K: np.ndarray | torch.Tensor, box: RenderBox, sigma: float = 1.0,
                            near: float = 0.05, chunk: int = 64) -> torch.Tensor:
    """Reference for :func:`render_silhouette`: every triangle against every pixel, no culling, plain
    autograd (slow; for tests and benchmarks). Same arguments and result."""
    batched = vertices.ndim == 3
    vertices, faces, tri_uv, _, valid = _prepare(vertices, faces, K, box, near, False)
    B, F = valid.shape
    H, W = box.out_height, box.out_width
    rows, cols = torch.meshgrid(torch.arange(H, dtype=vertices.dtype), torch.arange(W, dtype=vertices.dtype),
                                indexing="ij")
    p = torch.stack([cols.reshape(-1), rows.reshape(-1)], dim=-1)[None, :, None]  # (1, HW, 1, 2)
    S = torch.zeros(B, H * W, dtype=vertices.dtype)
    for start in range(0, F, chunk):
        t = tri_uv[:, None, start:start + chunk]  # (B, 1, f, 3, 2)
        s = _signed_scaled_d2(p, t[..., 0, :], t[..., 1, :], t[..., 2, :], sigma)  # (B, HW, f)
        S = S + (torch.nn.functional.softplus(s) * valid[:, None, start:start + chunk]).sum(-1)
    sil = (1.0 - torch.exp(-S)).reshape(B, H, W)
    return sil if batched else sil[0]


def render_depth(vertices: torch.Tensor, faces: torch.Tensor | np.ndarray, K: np.ndarray | torch.Tensor,
                 box: RenderBox, near: float = 0.05) -> torch.Tensor:
    """Hard z-buffer depth (metres along z) of a mesh in the render box, differentiable with respect to
    the depths of the visible triangles (perspective-correct interpolation; coverage itself is hard).

    Same arguments as :func:`render_silhouette`. Returns (H, W) or (B, H, W); +inf where nothing is hit.
    """
    batched = vertices.ndim == 3
    vertices, faces, tri_uv, z, valid = _prepare(vertices, faces, K, box, near, False)
    B, F = valid.shape
    H, W = box.out_height, box.out_width
    pairs = _enumerate_pairs(tri_uv, valid, box, 0.0)
    flat = tri_uv.reshape(B * F, 3, 2)
    a, b, c = (flat[pairs.tri, k] for k in range(3))
    p = pairs.px
    e0, e1, e2 = _cross2(c - b, p - b), _cross2(a - c, p - c), _cross2(b - a, p - a)  # opposite a, b, c
    area = e0 + e1 + e2
    with torch.no_grad():
        inside = (((e0 >= 0) & (e1 >= 0) & (e2 >= 0)) | ((e0 <= 0) & (e1 <= 0) & (e2 <= 0))) & (
            area.abs() > 1e-9)
    keep = inside.nonzero().squeeze(1)
    wts = torch.stack([e0[keep], e1[keep], e2[keep]], dim=1) / area[keep, None]
    zf = z.reshape(B, -1)[:, faces].reshape(B * F, 3)[pairs.tri[keep]]
    depth = 1.0 / (wts / zf).sum(1)  # 1/z is linear in screen space
    out = torch.full((B * H * W,), math.inf, dtype=vertices.dtype)
    out = out.scatter_reduce(0, pairs.pixel[keep], depth, reduce="amin", include_self=True)
    out = out.reshape(B, H, W)
    return out if batched else out[0]


def exact_mask(vertices: np.ndarray, faces: np.ndarray, K: np.ndarray, box: RenderBox) -> np.ndarray:
    """(H, W) bool hard silhouette by ray casting each render-pixel centre (Open3D BVH): the reference
    the soft renderer is checked against. Not differentiable."""
    from chore_eval.geometry.distances import MeshQuery

    Kg = box.grid_intrinsics(K)
    cols, rows = np.meshgrid(np.arange(box.out_width), np.arange(box.out_height))
    pix = np.stack([cols.ravel(), rows.ravel(), np.ones(cols.size)], axis=1)
    dirs = pix @ np.linalg.inv(Kg).T
    hit, _ = MeshQuery(vertices, faces).cast_rays(np.zeros_like(dirs), dirs)
    return np.isfinite(hit).reshape(box.out_height, box.out_width)


def occlusion_aware_loss(rendered: torch.Tensor, target: torch.Tensor | np.ndarray,
                         ignore: torch.Tensor | np.ndarray | None = None, reduction: str = "mean"
                         ) -> torch.Tensor:
    """Squared silhouette error that skips pixels covered by another instance (PHOSA, CHORE).

    rendered: (H, W) or (B, H, W) soft silhouette; target: (H, W) mask in [0, 1] of this instance;
    ignore: (H, W) mask of the other instances (pixels with ignore > 0.5 count nothing; ``target`` wins
    where both are set). reduction "mean" divides the sum by the pixel count, "sum" does not.
    Returns () or (B,).
    """
    target = torch.as_tensor(target, dtype=rendered.dtype)
    keep = torch.ones_like(target)
    if ignore is not None:
        ignore = torch.as_tensor(ignore, dtype=rendered.dtype)
        keep = ((ignore <= 0.5) | (target > 0.5)).to(rendered.dtype)
    err = ((rendered - target) ** 2 * keep).sum(dim=(-2, -1))
    if reduction == "sum":
        return err
    if reduction == "mean":
        return err / target.numel()
    raise ValueError(f"reduction must be 'mean' or 'sum', got {reduction!r}")


def mask_distance_transform(mask: np.ndarray) -> np.ndarray:
    """(H, W) float32 Euclidean distance (render pixels) from each pixel to the nearest pixel of ``mask``
    (> 0.5); 0 on the mask. Used by the edge term: Σ rendered · dt penalises coverage outside the mask."""
    outside = (np.asarray(mask) <= 0.5).astype(np.uint8)
    if not outside.any():
        return np.zeros(outside.shape, dtype=np.float32)
    if outside.all():
        return np.full(outside.shape, float(max(outside.shape)), dtype=np.float32)
    return cv2.distanceTransform(outside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def edge_loss(rendered: torch.Tensor, distance: torch.Tensor | np.ndarray,
              ignore: torch.Tensor | np.ndarray | None = None) -> torch.Tensor:
    """PHOSA's distance-transform term: mean over pixels of rendered × distance-to-mask (render pixels),
    skipping ``ignore`` pixels. rendered: (H, W) or (B, H, W); returns () or (B,)."""
    dist = torch.as_tensor(distance, dtype=rendered.dtype)
    if ignore is not None:
        dist = dist * (torch.as_tensor(ignore, dtype=rendered.dtype) <= 0.5)
    return (rendered * dist).sum(dim=(-2, -1)) / dist.numel()


#: IoU of a fitted object's silhouette with its mask below which the fit misses its mask: flagged in
#: ``k<view>.overlap.json``, ``run.json`` and the score report, and the start of the fitters' overlap
#: rescue (:mod:`chore_eval.fitting.rescue`). The measured distribution it rests on is in
#: reports/object_overlap/README.md.
LOW_OVERLAP_IOU = 0.25


@dataclass(frozen=True)
class MaskOverlap:
    """How a fitted object's silhouette meets its mask: ``iou`` of the rendered silhouette with the
    (visible) object mask, pixels of the person mask outside the object mask not counted (the object may
    be hidden there); ``centre_offset_px`` image pixels between the silhouette's and the mask's centroids
    (None when either is empty); ``rendered_px`` and ``mask_px`` their areas in image pixels."""

    iou: float
    centre_offset_px: float | None
    rendered_px: float
    mask_px: float

    def to_json(self) -> dict[str, float | None]:
        def rounded(value: float | None, digits: int) -> float | None:
            return None if value is None else round(float(value), digits)

        return {"object_mask_iou": rounded(self.iou, 4),
                "centre_offset_px": rounded(self.centre_offset_px, 1),
                "rendered_px": rounded(self.rendered_px, 1), "mask_px": rounded(self.mask_px, 1)}


def _centroid(mask: np.ndarray) -> np.ndarray | None:
    rows, cols = np.nonzero(mask)
    return None if rows.size == 0 else np.array([cols.mean(), rows.mean()])


def mask_overlap(vertices: np.ndarray, faces: np.ndarray, K: np.ndarray, obj_mask: np.ndarray,
                 person_mask: np.ndarray | None = None, max_resolution: int = 512) -> MaskOverlap:
    """The overlap of a mesh's silhouette with an object mask, for every method alike.

    vertices (V, 3) camera-frame metres, faces (F, 3), K (3, 3) the intrinsics of the (H, W) masks.
    The silhouette is rendered (:func:`render_silhouette`, σ 0.2 render pixels: nearly hard; > 0.5
    counts) in one box holding both the mask and the projected mesh (clipped to the image grown by half
    its size on each side), at the image's pixel size or ``max_resolution`` for the longer side."""
    obj_mask = np.asarray(obj_mask, dtype=bool)
    H, W = obj_mask.shape
    vertices = np.asarray(vertices, dtype=np.float64)
    front = vertices[vertices[:, 2] > 0.05]
    boxes = []
    if front.size:
        uv = front[:, :2] / front[:, 2:3] * np.diag(K)[:2] + K[:2, 2]
        boxes.append((*uv.min(0), *uv.max(0)))
    mask_bounds = mask_box(obj_mask)
    if mask_bounds is not None:
        boxes.append(tuple(float(b) for b in mask_bounds))
    mask_px = float(obj_mask.sum())
    if not boxes:
        return MaskOverlap(0.0, None, 0.0, mask_px)
    u0 = max(min(b[0] for b in boxes), -0.5 * W) - 2
    v0 = max(min(b[1] for b in boxes), -0.5 * H) - 2
    u1 = min(max(b[2] for b in boxes), 1.5 * W) + 2
    v1 = min(max(b[3] for b in boxes), 1.5 * H) + 2
    width, height = max(int(math.ceil(u1 - u0)), 1), max(int(math.ceil(v1 - v0)), 1)
    shrink = min(1.0, max_resolution / max(width, height))
    box = RenderBox(int(math.floor(u0)), int(math.floor(v0)), width, height,
                    max(1, int(round(width * shrink))), max(1, int(round(height * shrink))))
    with torch.no_grad():
        rendered = render_silhouette(torch.as_tensor(vertices), faces, K, box, sigma=0.2).numpy() > 0.5
    target = box.crop(obj_mask) > 0.5
    counted = np.ones_like(target) if person_mask is None else (box.crop(person_mask) <= 0.5) | target
    union = ((rendered | target) & counted).sum()
    iou = float((rendered & target).sum() / union) if union else 0.0
    pixel_area = (box.width / box.out_width) * (box.height / box.out_height)
    seen, wanted = _centroid(rendered), _centroid(obj_mask)
    offset = None
    if seen is not None and wanted is not None:
        seen_image = np.array([box.x - 0.5 + (seen[0] + 0.5) * box.width / box.out_width,
                               box.y - 0.5 + (seen[1] + 0.5) * box.height / box.out_height])
        offset = float(np.linalg.norm(seen_image - wanted))
    return MaskOverlap(iou, offset, float(rendered.sum()) * pixel_area, mask_px)


def mask_anchor_loss(centre: torch.Tensor, K: np.ndarray | torch.Tensor, mask_centroid: np.ndarray,
                     side: float) -> torch.Tensor:
    """Squared image distance of an object's projected centre ``centre`` (3,) (camera frame, metres)
    from its mask's centroid (2,) (pixels of K), in units of the mask box's longer ``side`` (pixels).
    Unlike the silhouette terms it reaches any distance: it pulls back an object whose silhouette has
    left its mask's render box (PHOSA's joint stage, the CHORE fitter's O2 and O3, both opt-in)."""
    K = torch.as_tensor(np.asarray(K, dtype=np.float64), dtype=centre.dtype)
    uv = centre[:2] / centre[2].clamp(min=0.05) * torch.stack([K[0, 0], K[1, 1]]) + K[:2, 2]
    return (((uv - torch.as_tensor(mask_centroid, dtype=centre.dtype)) / side) ** 2).sum()


def mask_centroid_and_side(mask: np.ndarray) -> tuple[np.ndarray, float] | None:
    """(centroid (2,) pixels, longer side of its box in pixels) of an (H, W) mask, None when empty: what
    :func:`mask_anchor_loss` anchors to."""
    box = mask_box(mask)
    if box is None:
        return None
    return _centroid(np.asarray(mask) > 0.5), float(max(box[2] - box[0], box[3] - box[1]) + 1)
