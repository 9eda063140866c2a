"""stereo-dso's tracker: direct photometric alignment of one frame against the points of the
window's keyframes, coarse to fine over an image pyramid, with an affine brightness model and
Huber weights (Levenberg-Marquardt on SE(3) x (a, b)). Each point's inverse depth is a parameter
too, held to its keyframe's estimate within that point's accuracy and eliminated by a Schur
complement. Motion hypotheses (DSO's) are aligned on the coarse levels and the best refined.
Also the checks that tell an alignment that lost track."""

import numpy as np

from core.frames import exp_se3, index_intrinsics, invert_se3, make_rigid, rotation_angle_deg

from .dso_images import gradients
from .pixels import sample


class Tracker:
    """Direct image alignment of one frame against 3D points with reference intensities. A point is
    its keyframe's camera centre c, the ray r of its pixel (world frame, unit depth), its inverse
    depth rho (X = c + r / rho) and the weight of rho's prior."""

    def __init__(self, K, config):
        self.K = K
        self.cfg = config

    def align(self, pyr, points, refs, guesses, affine=(1.0, 0.0)):
        """Refines T_cw (world -> camera) and (a, b) so that I(project(T_cw X)) = a*ref + b, with
        the points' inverse depths free within their prior. `points`: (centres, rays, rho, prior):
        (N, 3), (N, 3), (N,), (N,). `guesses`: one T_cw or a list of them (DSO's motion hypotheses);
        each is aligned on the coarse levels and the one with the lowest cost is refined on the
        fine levels. Returns (T_cw, (a, b), stats dict); the adjusted depths are not kept (the
        keyframes' own refinement sets them)."""
        guesses = [guesses] if np.ndim(guesses) == 2 else list(guesses)
        grads = [gradients(img) for img in pyr]
        top = len(pyr) - 1
        split = max(top - 1, 0)  # levels top..split are coarse
        best = None
        for T0 in guesses:
            T, a, b, rho, cost = self._levels(
                pyr, grads, points, refs, T0, affine, range(top, split - 1, -1)
            )
            # a later hypothesis must do clearly better: the no-motion one otherwise wins where
            # light moving with the car (headlights) or rain favours standing still
            if best is None or cost < best[4] * self.cfg.hypothesis_margin:
                best = (T, a, b, rho, cost)
        T, a, b, rho, _ = self._levels(
            pyr, grads, points, refs, best[0], affine, range(split - 1, -1, -1), start=best[1:4]
        )
        T = make_rigid(T)  # rounding off SO(3) would otherwise grow ~2.4x a frame
        centres, rays = points[:2]
        return T, (a, b), self._quality(pyr[0], centres + rays / rho[:, None], refs[0], T, a, b)

    def _levels(self, pyr, grads, points, refs, T_cw, affine, levels, start=None):
        """Levenberg-Marquardt over the given pyramid levels, coarse to fine; returns T, a, b,
        the inverse depths and the mean robust cost at the last level."""
        a, b, rho = start if start is not None else (*affine, points[2])
        T = T_cw.copy()
        cost = np.inf
        for level in levels:
            T, a, b, rho, cost = self._level(
                pyr[level], grads[level], level, refs[level], points, T, a, b, rho, affine
            )
        return T, a, b, rho, cost

    def _level(self, img, grad, level, ref, points, T, a, b, rho, affine):
        """Gauss-Newton / Levenberg-Marquardt on one pyramid level (cost inf: too few points in
        view)."""
        cfg = self.cfg
        centres, rays, rho0, prior = points
        gx, gy = grad
        Kl = index_intrinsics(self.K, level)
        lam = 1e-4
        previous = None
        cost = np.inf
        for _ in range(cfg.iterations):
            res = self._residuals(img, gx, gy, Kl, centres, rays, rho, ref, T, a, b)
            if res is None:
                return T, a, b, rho, np.inf
            seen, r, J, J_rho, w = res
            off = rho[seen] - rho0[seen]
            cost = (float(np.sum(w * r * r)) + float(np.sum(prior[seen] * off * off))) / len(r)
            if previous is not None and cost > previous[0] * 1.0001:
                # the step made it worse: undo it and damp more
                cost, T, a, b, rho, (seen, r, J, J_rho, w) = previous
                off = rho[seen] - rho0[seen]
                lam *= 10
            else:
                lam = max(lam / 2, 1e-6)
            step = self._step(r, J, J_rho, w, prior[seen], off, lam, (a, b), affine)
            if step is None:
                break
            delta, rho_step = step
            previous = (cost, T, a, b, rho, res)
            T = exp_se3(delta[:6]) @ T
            a, b = a + delta[6], b + delta[7]
            rho = rho.copy()
            rho[seen] = np.clip(
                rho[seen] - rho_step, 1.0 / (4 * cfg.max_depth), 1.0 / (0.25 * cfg.min_depth)
            )
            if np.abs(delta[:6]).max() < 1e-5:
                break
        return T, a, b, rho, cost

    def _step(self, r, J, J_rho, w, prior, off, lam, ab, affine):
        """The damped step of pose and brightness (8,) with the inverse depths eliminated by the
        Schur complement (each is one point's alone), and the step of those inverse depths; None
        where the system is singular."""
        # per point: H_dd (scalar), g_d and the coupling H_pd (8) with pose and brightness
        H_dd = (w * J_rho * J_rho + prior) * (1 + lam)
        g_d = w * J_rho * r + prior * off
        H_pd = J * (w * J_rho)[:, None]
        H = J.T @ (J * w[:, None])
        H[np.diag_indices(8)] *= 1 + lam
        H -= (H_pd / H_dd[:, None]).T @ H_pd
        g = J.T @ (w * r) - H_pd.T @ (g_d / H_dd)
        # brightness prior: (a, b) stay near the previous frame's unless the data insist
        n, weight = len(r), self.cfg.affine_prior
        H[6, 6] += weight * n * 1e4
        H[7, 7] += weight * n
        g[6] += weight * n * 1e4 * (ab[0] - affine[0])
        g[7] += weight * n * (ab[1] - affine[1])
        try:
            delta = -np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            return None
        return delta, (g_d + H_pd @ delta) / H_dd

    def _project(self, Kl, points, T, shape):
        Xc = points @ T[:3, :3].T + T[:3, 3]
        z = Xc[:, 2]
        front = z > 0.1
        zs = np.where(front, z, 1.0)
        u = Kl[0, 0] * Xc[:, 0] / zs + Kl[0, 2]
        v = Kl[1, 1] * Xc[:, 1] / zs + Kl[1, 2]
        h, w = shape
        inside = front & (u >= 1) & (u < w - 2) & (v >= 1) & (v < h - 2)
        return Xc, np.stack([u, v], axis=1), inside

    def _residuals(self, img, gx, gy, Kl, centres, rays, rho, ref, T, a, b):
        """Indices of the points in view, their residuals, Huber weights and derivatives by
        (pose, a, b) (N, 8) and by their inverse depth (N,)."""
        Xc, uv, inside = self._project(Kl, centres + rays / rho[:, None], T, img.shape)
        if inside.sum() < 8:
            return None
        seen = np.flatnonzero(inside)
        Xc, uv, ref = Xc[seen], uv[seen], ref[seen]
        r = sample(img, uv) - (a * ref + b)
        k = self.cfg.huber
        ar = np.abs(r)
        w = np.where(ar <= k, 1.0, k / np.maximum(ar, 1e-9))
        x, y, z = Xc[:, 0], Xc[:, 1], Xc[:, 2]
        u = sample(gx, uv) * Kl[0, 0] / z
        v = sample(gy, uv) * Kl[1, 1] / z
        c = -(u * x + v * y) / z
        J = np.empty((len(r), 8))
        J[:, 0], J[:, 1], J[:, 2] = u, v, c
        J[:, 3] = y * c - z * v  # (X x (u, v, c)) components
        J[:, 4] = z * u - x * c
        J[:, 5] = x * v - y * u
        J[:, 6] = -ref
        J[:, 7] = -1.0
        dX = -(rays[seen] @ T[:3, :3].T) / (rho[seen] ** 2)[:, None]  # camera-frame d X / d rho
        return seen, r, J, u * dX[:, 0] + v * dX[:, 1] + c * dX[:, 2], w

    def _quality(self, img, points, ref, T, a, b):
        Kl = index_intrinsics(self.K, 0)
        _, uv, inside = self._project(Kl, points, T, img.shape)
        n_in = int(inside.sum())
        if n_in == 0:
            return dict(visible=0, visible_fraction=0.0, inliers=0.0, rmse=float("inf"))
        r = sample(img, uv[inside]) - (a * ref[inside] + b)
        good = np.abs(r) < 2 * self.cfg.huber
        return dict(
            visible=n_in,
            visible_fraction=n_in / len(points),
            inliers=float(good.mean()),
            rmse=float(np.sqrt(np.mean(r[good] ** 2))) if good.any() else float("inf"),
        )


def alignment_failure(cfg, st, pose, T_guess, affine):
    """Why an alignment counts as tracking lost, or None: too few points in view or inliers, too
    large a residual, a jump from the guess it started from, or an implausible brightness gain.
    `st`: align's stats; `pose`: the camera-to-world it found; `affine`: its (a, b)."""
    jump = float(np.linalg.norm(pose[:3, 3] - invert_se3(T_guess)[:3, 3]))
    if st["visible"] < cfg.min_points:
        return f"only {st['visible']} window points in view"
    if st["inliers"] < cfg.min_inliers:
        return f"{st['inliers']:.0%} photometric inliers"
    if st["rmse"] > cfg.max_rmse:
        return f"residual {st['rmse']:.1f} grey levels"
    if jump > cfg.max_jump or not np.all(np.isfinite(pose)):
        return f"pose jumped {jump:.2f} m from the prediction"
    if not 0.3 < affine[0] < 3.0:
        return f"brightness gain {affine[0]:.2f} implausible"
    return None


def disagreement(cfg, ours, theirs):
    """Why the tracked motion since the last keyframe (`ours`, 4x4) disagrees with the traversal's
    own (`theirs`, INS/odometry), as an IMU-aided VO checks, or None."""
    gap = float(np.linalg.norm(ours[:3, 3] - theirs[:3, 3]))
    angle = rotation_angle_deg(theirs[:3, :3].T @ ours[:3, :3])
    if gap > cfg.check_distance + cfg.check_fraction * np.linalg.norm(theirs[:3, 3]):
        return f"motion disagrees with the traversal's by {gap:.2f} m"
    if cfg.check_angle > 0 and angle > cfg.check_angle:
        return f"rotation disagrees with the traversal's by {angle:.1f} degrees"
    return None
