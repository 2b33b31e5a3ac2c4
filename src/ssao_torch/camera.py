"""Camera geometry: intrinsics, unprojection, normals from depth, masks, depth buffers.

Spaces (docs/CONVENTIONS.md, stated once here):

* view space: OpenCV camera at the origin, x right, y down, z forward, scene units;
* pixel ``(u, v)``: u = column, v = row from the top, centre at integer coordinates;
* perspective: ``X = z * K^-1 [u, v, 1]^T`` with ``z`` the linear depth along the optical
  axis (what :func:`kornia.geometry.depth.depth_to_3d_v2` computes);
* orthographic (explicit option): ``X = (K^-1 [u, v, 1]^T)_xy`` with ``z`` as is, so
  ``fx, fy`` are pixels per scene unit.

Nothing here validates user input (``api.py`` did) or moves tensors between devices.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from .vec3 import cross3, dot3

__all__ = [
    "intrinsics_from_fov",
    "valid_mask",
    "fill_background",
    "pixel_grid",
    "depth_to_points",
    "normals_from_depth",
    "orient_normals",
    "orthonormal_basis",
    "view_directions",
    "linear_depth_from_buffer",
    "pixels_per_unit",
]


def intrinsics_from_fov(
    fov_degrees: float,
    height: int,
    width: int,
    *,
    axis: str = "horizontal",
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> Tensor:
    """Pinhole intrinsics with square pixels and the principal point at the image centre.

    Args:
        fov_degrees: full field of view in degrees, in (0, 180).
        height, width: image size in pixels.
        axis: ``"horizontal"`` (the fov spans the width) or ``"vertical"`` (the height).

    Returns:
        ``(3, 3)`` K in pixels; the centre is ``((W - 1) / 2, (H - 1) / 2)`` because pixel
        centres sit at integer coordinates.

    Example:
        >>> K = intrinsics_from_fov(90.0, 4, 6)
        >>> K[0, 0].item(), K[0, 2].item(), K[1, 2].item()
        (3.0, 2.5, 1.5)
    """
    if not 0.0 < float(fov_degrees) < 180.0:
        raise ValueError(f"fov_degrees must be in (0, 180), got {fov_degrees}")
    if axis not in ("horizontal", "vertical"):
        raise ValueError(f"axis must be 'horizontal' or 'vertical', got {axis!r}")
    span = width if axis == "horizontal" else height
    f = 0.5 * span / math.tan(math.radians(float(fov_degrees)) / 2.0)
    return torch.tensor(
        [[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]],
        dtype=dtype,
        device=device,
    )


def valid_mask(depth: Tensor) -> Tensor:
    """Valid (foreground) pixels: finite and ``> 0``.

    Args:
        depth: ``(B, 1, H, W)`` linear depth.

    Returns:
        ``(B, 1, H, W)`` bool.

    Example:
        >>> valid_mask(torch.tensor([[[[1.0, 0.0, float("nan"), float("inf"), -2.0]]]]))
        tensor([[[[ True, False, False, False, False]]]])
    """
    return torch.isfinite(depth) & (depth > 0)


def fill_background(depth: Tensor, valid: Tensor) -> Tensor:
    """Replace background pixels by a finite depth far behind every valid one.

    A far fill means that a tap landing on background sees a surface far behind the
    receiver: it never occludes (a horizon far below, a depth ratio far from the window).
    ``torch.where`` routes no gradient into the background pixels' own values, and NaN/inf
    never reach the arithmetic. The fill is a function of the largest valid depth and keeps
    its gradient: a tap that blends a silhouette with the background depends on that pixel,
    and autograd sees it (no output depends on an input through a path without gradient).

    Args:
        depth: ``(B, 1, H, W)`` linear depth; valid: ``(B, 1, H, W)`` bool.

    Returns:
        ``(B, 1, H, W)`` depth, finite everywhere; background = 4 * (largest valid depth) + 1
        of its batch item.
    """
    safe = torch.where(valid, depth, torch.zeros((), dtype=depth.dtype, device=depth.device))
    far = safe.flatten(1).amax(dim=1).view(-1, 1, 1, 1) * 4.0 + 1.0
    return torch.where(valid, safe, far)


def pixel_grid(height: int, width: int, *, dtype: torch.dtype, device: torch.device) -> Tensor:
    """Pixel centre coordinates.

    Returns:
        ``(2, H, W)``: channel 0 is u (column), channel 1 is v (row), integers.
    """
    v, u = torch.meshgrid(
        torch.arange(height, dtype=dtype, device=device),
        torch.arange(width, dtype=dtype, device=device),
        indexing="ij",
    )
    return torch.stack((u, v))


def depth_to_points(depth: Tensor, K: Tensor, *, orthographic: bool = False) -> Tensor:
    """View-space positions of every pixel.

    Args:
        depth: ``(B, 1, H, W)`` linear view-space z (finite: fill the background first).
        K: ``(B, 3, 3)`` intrinsics in pixels, ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``
            (a skew ``s`` allowed; the entries below the diagonal and ``K[2, 2]`` are not read).
        orthographic: treat K as an orthographic camera (fx, fy in pixels per scene unit).

    Returns:
        ``(B, 3, H, W)`` positions ``X, Y, Z``; differentiable in depth and K.

    Example:
        >>> K = torch.tensor([[[2.0, 0.0, 1.0], [0.0, 2.0, 1.0], [0.0, 0.0, 1.0]]])
        >>> depth_to_points(torch.full((1, 1, 3, 3), 2.0), K)[0, :, 0, 0].tolist()
        [-1.0, -1.0, 2.0]
    """
    _, _, h, w = depth.shape
    fx, skew, cx, fy, cy = (K[:, i, j].view(-1, 1, 1, 1) for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2)))
    u = torch.arange(w, dtype=depth.dtype, device=depth.device).view(1, 1, 1, w)
    v = torch.arange(h, dtype=depth.dtype, device=depth.device).view(1, 1, h, 1)
    # K^-1 (u, v, 1) by back substitution (K is upper triangular): no 3 x 3 solve per pixel
    y = ((v - cy) / fy).expand(-1, -1, h, w)  # (B, 1, H, W)
    x = (u - cx - skew * y) / fx
    if orthographic:
        return torch.cat((x, y, depth), dim=1)
    # kornia.geometry.depth.depth_to_3d_v2 computes the same product with a general solve.
    return torch.cat((x * depth, y * depth, depth), dim=1)


def _one_sided(points: Tensor, dim: int, orthographic: bool = False, valid: Tensor | None = None) -> Tensor:
    """Per pixel, the one-sided difference along ``dim`` towards the pixel's own surface.

    Two rules, as engines pick the side (Turanszki 2019, "Improved normal reconstruction
    from depth"; Wu 2021, "Accurate normal reconstruction from depth buffer"):

    * two neighbours on each side: the side whose two neighbours, extrapolated linearly,
      predict the pixel's depth better (Wu's rule). The extrapolation is of ``1 / z`` (of
      ``z`` for an orthographic camera), which is affine in the pixel on any plane, so that
      a plane's pixels always pick a side on the plane; the smaller depth difference alone
      picks the wrong side just beyond a convex edge, where the other surface is nearer in
      depth but at another slope;
    * one neighbour on a side (the second and the last but one pixel), or a background pixel
      among the four neighbours (whose point lies far away and would spoil the
      extrapolation): the side with the smaller depth difference (Turanszki's rule); the
      first and last pixels have one side.

    Args:
        points: ``(B, 3, H, W)`` with ``z > 0``; dim: 2 (rows) or 3 (columns).
        orthographic: extrapolate ``z`` rather than ``1 / z``.
        valid: optional ``(B, 1, H, W)`` bool, False on background pixels.

    Returns:
        ``(B, 3, H, W)`` difference vectors (a forward difference in orientation).
    """
    n = points.shape[dim]
    if n < 2:
        return torch.zeros_like(points)
    fwd = points.narrow(dim, 1, n - 1) - points.narrow(dim, 0, n - 1)  # p[i+1] - p[i], i < n - 1
    # Inside, element i chooses between forward fwd[i] and backward fwd[i - 1]; the first
    # element has only the forward difference, the last only the backward one.
    forward, backward = fwd.narrow(dim, 1, n - 2), fwd.narrow(dim, 0, n - 2)  # i = 1 .. n - 2
    smaller = forward[:, 2:3].abs() <= backward[:, 2:3].abs()  # (B, 1, ., .)
    if n >= 5:
        # i = 2 .. n - 3: the error of predicting w[i] from w[i+1], w[i+2] and from w[i-1], w[i-2].
        z = points[:, 2:3].detach()  # the choice only: no gradient
        w = z if orthographic else 1.0 / z
        centre = w.narrow(dim, 2, n - 4)
        ahead = (2.0 * w.narrow(dim, 3, n - 4) - w.narrow(dim, 4, n - 4) - centre).abs()
        behind = (2.0 * w.narrow(dim, 1, n - 4) - w.narrow(dim, 0, n - 4) - centre).abs()
        wu = ahead <= behind  # (B, 1, ., .) at i = 2 .. n - 3
        if valid is not None:
            around = (valid.narrow(dim, 0, n - 4) & valid.narrow(dim, 1, n - 4)
                      & valid.narrow(dim, 3, n - 4) & valid.narrow(dim, 4, n - 4))
            wu = torch.where(around, wu, smaller.narrow(dim, 1, n - 4))
        smaller = torch.cat((smaller.narrow(dim, 0, 1), wu, smaller.narrow(dim, n - 3, 1)), dim=dim)
    inner = torch.where(smaller, forward, backward)
    return torch.cat((fwd.narrow(dim, 0, 1), inner, fwd.narrow(dim, n - 2, 1)), dim=dim)


def normals_from_depth(points: Tensor, valid: Tensor | None = None, *,
                       orthographic: bool = False, far: Tensor | None = None) -> Tensor:
    """Unit normals from view-space positions, not smeared across depth edges.

    Per axis the one-sided difference towards the pixel's own surface is taken (the side
    chosen from two neighbours each way, and by the smaller difference at the border and
    next to background, :func:`_one_sided`), then ``n = normalize(dY/du x dX/dv)`` oriented
    towards the camera (``n . X < 0``).

    Args:
        points: ``(B, 3, H, W)`` view-space positions (finite).
        valid: optional ``(B, 1, H, W)`` bool; background pixels get the normal ``-z``
            (facing the camera), and valid pixels never difference into the background.
        orthographic: face the normals against +z rather than against the pixel's ray.
        far: the distance background points are pushed to (a scalar tensor, no gradient);
            None = ``1e3`` times the largest coordinate of ``points`` plus 1. A caller that
            computes a band of rows passes the whole image's, to get the image's normals.

    Returns:
        ``(B, 3, H, W)`` unit normals; finite everywhere, also on 1-pixel-wide images
        (where a missing axis falls back to facing the camera).

    Example:
        >>> K = torch.tensor([[[4.0, 0.0, 2.0], [0.0, 4.0, 2.0], [0.0, 0.0, 1.0]]])
        >>> pts = depth_to_points(torch.full((1, 1, 5, 5), 3.0), K)
        >>> normals_from_depth(pts)[0, :, 2, 2].tolist()
        [0.0, 0.0, -1.0]
    """
    if valid is not None:
        # Background points are pushed far away so that the smaller difference never takes
        # them (and next to them the side is chosen by that rule, see _one_sided).
        if far is None:
            far = points.detach().abs().amax() * 1e3 + 1.0
        points = torch.where(valid, points, points.detach() * 0 + far)
    du = _one_sided(points, 3, orthographic, valid)  # (B, 3, H, W), along columns
    dv = _one_sided(points, 2, orthographic, valid)  # (B, 3, H, W), along rows
    n = cross3(dv, du)
    n = orient_normals(n, view_directions(points, orthographic))
    if valid is not None:
        facing = torch.zeros_like(n)
        facing[:, 2] = -1.0
        n = torch.where(valid, n, facing)
    return n


def orthonormal_basis(n: Tensor) -> tuple[Tensor, Tensor]:
    """A tangent and bitangent of unit normals, without a division by zero for any normal
    (Duff, Burgess, Christensen, Hery, Kensler, Liani, Villemin 2017, "Building an
    Orthonormal Basis, Revisited").

    Args:
        n: ``(B, 3, H, W)`` unit normals.

    Returns:
        ``t, b``: ``(B, 3, H, W)`` each, with ``(t, b, n)`` right-handed and orthonormal.

    Example:
        >>> t, b = orthonormal_basis(torch.tensor([0.0, 0.0, 1.0]).view(1, 3, 1, 1))
        >>> t.flatten().tolist(), b.flatten().tolist()
        ([1.0, -0.0, -0.0], [-0.0, 1.0, -0.0])
    """
    x, y, z = n[:, 0:1], n[:, 1:2], n[:, 2:3]
    sign = torch.where(z >= 0, 1.0, -1.0).to(n.dtype)
    a = -1.0 / (sign + z)
    c = x * y * a
    t = torch.cat((1.0 + sign * x * x * a, sign * c, -sign * x), dim=1)
    b = torch.cat((c, sign + y * y * a, -y), dim=1)
    return t, b


def view_directions(points: Tensor, orthographic: bool = False) -> Tensor:
    """Directions from the eye to each point: ``X`` (perspective) or ``+z`` (orthographic).

    Args:
        points: ``(B, 3, H, W)``.

    Returns:
        ``(B, 3, H, W)``, not normalised.
    """
    if not orthographic:
        return points
    view = torch.zeros_like(points)
    view[:, 2] = 1.0
    return view


def orient_normals(normals: Tensor, view: Tensor, eps: float = 1e-12) -> Tensor:
    """Normalise and flip normals to face the camera (``n . view < 0``).

    A zero vector (no neighbour, degenerate surface) becomes ``-view / |view|``.

    Args:
        normals: ``(B, 3, H, W)`` any length.
        view: ``(B, 3, H, W)`` eye-to-point directions (:func:`view_directions`).

    Returns:
        ``(B, 3, H, W)`` unit normals.
    """
    to_eye = -view / torch.sqrt(dot3(view, view)).unsqueeze(1).clamp_min(eps)
    length2 = dot3(normals, normals).unsqueeze(1)
    degenerate = length2 <= eps * eps
    # Safe normalisation: no gradient through the degenerate branch, no division by 0.
    safe = torch.where(degenerate, to_eye, normals)
    safe = safe * torch.rsqrt(dot3(safe, safe).unsqueeze(1).clamp_min(eps * eps))
    sign = torch.where(dot3(safe, view).unsqueeze(1) > 0, -1.0, 1.0).to(safe.dtype)
    return safe * sign


def linear_depth_from_buffer(
    buffer: Tensor,
    near: float,
    far: float = math.inf,
    *,
    reversed_z: bool = False,
    ndc_range: str = "01",
) -> Tensor:
    """Linear view-space z from a hardware (perspective) depth buffer.

    The stored value ``d`` of a standard projection is ``far * (z - near) / (z * (far - near))``
    (0 at the near plane, 1 at the far plane); with an infinite far plane it is
    ``1 - near / z``. Reversed-Z stores ``1 - d``. ``ndc_range="-11"`` takes OpenGL NDC
    depth in [-1, 1] (mapped to [0, 1] first).

    Args:
        buffer: ``(B, 1, H, W)`` stored depth.
        near: near plane distance > 0; far: far plane distance > near, or ``math.inf``.

    Returns:
        ``(B, 1, H, W)`` linear depth; pixels at the clear value (the far plane, or
        beyond the range) become 0 = background.

    Example:
        >>> d = torch.tensor([[[[0.0, 0.5, 1.0]]]])
        >>> linear_depth_from_buffer(d, 1.0).flatten().tolist()
        [1.0, 2.0, 0.0]
        >>> linear_depth_from_buffer(d, 1.0, reversed_z=True).flatten().tolist()
        [0.0, 2.0, 1.0]
    """
    if not near > 0:
        raise ValueError(f"near must be > 0, got {near}")
    if not far > near:
        raise ValueError(f"far must be > near ({near}), got {far}")
    if ndc_range not in ("01", "-11"):
        raise ValueError(f"ndc_range must be '01' or '-11', got {ndc_range!r}")
    d = buffer * 0.5 + 0.5 if ndc_range == "-11" else buffer
    if reversed_z:
        d = 1.0 - d
    # z = near * far / (far - d * (far - near)); for far = inf: z = near / (1 - d).
    if math.isinf(far):
        denom = 1.0 - d
        scale = near
    else:
        denom = far - d * (far - near)
        scale = near * far
    ok = torch.isfinite(d) & (d >= 0) & (d < 1)
    safe = torch.where(ok, denom, torch.ones_like(denom))
    return torch.where(ok, scale / safe, torch.zeros_like(d))


def pixels_per_unit(points_z: Tensor, K: Tensor, *, orthographic: bool = False) -> Tensor:
    """How many pixels one scene unit spans at each pixel's depth (screen-space radius).

    Args:
        points_z: ``(B, 1, H, W)`` linear depth (finite, > 0); K: ``(B, 3, 3)``.

    Returns:
        ``(B, 1, H, W)``: ``f / z`` (perspective) or ``f`` (orthographic), with
        ``f = sqrt(fx * fy)``.
    """
    f = torch.sqrt(K[:, 0, 0] * K[:, 1, 1]).view(-1, 1, 1, 1)
    if orthographic:
        return f.expand_as(points_z)
    return f / points_z
