"""Joint photometric adjustment of stereo-dso's window of keyframes (DSO's windowed bundle
adjustment, without marginalisation): the poses of all keyframes but the oldest (the gauge) and
the inverse depths of all their points minimise the Huber-weighted photometric error of every
point in every other keyframe of the window, each depth held to its stereo estimate within its
accuracy. Frame-by-frame tracking constrains a new keyframe only by the window's points seen in
it; here its own points, seen in the older keyframes, constrain it too, and the older keyframes
are corrected by what the newer ones see. Only the poses are kept: the depths are nuisance
parameters, as in tracking (their refinement is recon.depth_refine's), so no information is
counted twice."""

import numpy as np

from core.frames import backproject, exp_se3, invert_se3, make_rigid

from .pixels import sample

# residuals beyond this many Huber widths (the tracker's inlier bound) are occlusions or changes
OUTLIER = 2.0


def adjust_window(keyframes, baseline, config, iterations, levels=1):
    """Refined camera-to-world poses (list, the first unchanged) of `keyframes` (Keyframe objects
    with `levels`, each tracking-pyramid level with its x and y gradients as (H, W, 3), and
    `affine` set): `iterations` of Levenberg-Marquardt on each of the `levels` finest levels,
    coarse to fine."""
    poses = [kf.pose.copy() for kf in keyframes]
    if len(keyframes) < 2 or iterations <= 0:
        return poses
    window = _Window(keyframes, baseline, config)
    rho = window.rho_prior.copy()
    for level in range(levels - 1, -1, -1):
        poses, rho = window.adjust(level, poses, rho, iterations)
    return poses


class _Window:
    """The adjustment's fixed parts: each (thinned) point of a keyframe, as a ray of its host
    keyframe with an inverse-depth prior, observed in every other keyframe of the window."""

    def __init__(self, keyframes, baseline, config):
        self.keyframes, self.config = keyframes, config
        n = self.n = len(keyframes)
        fb = keyframes[0].K[0, 0] * baseline
        # at most `window_points` points, evenly thinned (deterministic): the cost grows with them
        total = sum(len(kf.xy) for kf in keyframes)
        self.picks = picks = [
            np.linspace(
                0, len(kf.xy) - 1, int(len(kf.xy) * min(1.0, config.window_points / total))
            ).astype(int)
            for kf in keyframes
        ]
        host = np.concatenate([np.full(len(p), k) for k, p in enumerate(picks)])
        P = self.P = len(host)
        self.rays = np.concatenate(
            [backproject(kf.K, kf.xy[p], np.ones(len(p))) for kf, p in zip(keyframes, picks)]
        )
        self.rho_prior = np.concatenate([1.0 / kf.depth[p] for kf, p in zip(keyframes, picks)])
        self.w_prior = np.concatenate(
            [kf.depth_prior(fb, config.photometric_sigma)[p] for kf, p in zip(keyframes, picks)]
        )
        # every point in every keyframe of the window but its own
        self.point = np.repeat(np.arange(P), n - 1)
        self.target = (host[self.point] + 1 + np.tile(np.arange(n - 1), P)) % n
        self.hostr = host[self.point]
        # brightness of the target relative to the host: I_t = a_t / a_h (I_h - b_h) + b_t
        aff = np.array([kf.affine for kf in keyframes], np.float64)
        self.gain = aff[self.target, 0] / aff[self.hostr, 0]
        self.bias = aff[self.target, 1] - self.gain * aff[self.hostr, 1]

    def adjust(self, level, poses, rho, iterations):
        """`iterations` of Levenberg-Marquardt on one pyramid level: (poses, inverse depths)."""
        current = self.terms(level, poses, rho)
        if current is None:
            return poses, rho
        cost = self.cost(current, rho)
        lam = 1e-4
        for _ in range(iterations):
            step = self.step(current, poses, rho, lam)
            if step is None:
                break
            delta, new_poses, new_rho = step
            new = self.terms(level, new_poses, new_rho)
            new_cost = self.cost(new, new_rho) if new is not None else np.inf
            if new_cost < cost:
                poses, rho, current, cost = new_poses, new_rho, new, new_cost
                lam = max(lam / 2, 1e-6)
                if np.abs(delta).max() < 1e-5:
                    break
            else:
                lam *= 10
        return poses, rho

    def step(self, current, poses, rho, lam):
        """The damped step from the rows `current` (terms): (delta (6n,), poses, inverse depths)
        after it, or None where the system is singular."""
        n, P, config = self.n, self.P, self.config
        pid, r, wt, J, J_rho = current
        # the inverse depths eliminated by the Schur complement (each is one point's alone)
        H_dd = (np.bincount(pid, wt * J_rho * J_rho, P) + self.w_prior) * (1 + lam)
        g_d = np.bincount(pid, wt * J_rho * r, P) + self.w_prior * (rho - self.rho_prior)
        rows = J * (wt * J_rho)[:, None]
        H_pd = np.stack([np.bincount(pid, rows[:, c], P) for c in range(6 * n)], 1)
        # einsum, not BLAS: a multi-threaded BLAS sums in another order with other thread
        # counts, and the same traversal must give the same bytes in a worker and outside one
        H = np.einsum("mi,mj->ij", J, J * wt[:, None])
        H[np.diag_indices(6 * n)] *= 1 + lam
        H -= np.einsum("pi,pj->ij", H_pd / H_dd[:, None], H_pd)
        g = np.einsum("mi,m->i", J, wt * r) - np.einsum("pi,p->i", H_pd, g_d / H_dd)
        delta = np.zeros(6 * n)
        try:
            delta[6:] = -np.linalg.solve(H[6:, 6:], g[6:])  # the oldest keyframe holds the gauge
        except np.linalg.LinAlgError:
            return None
        new_poses = [poses[0]] + [
            make_rigid(invert_se3(exp_se3(delta[6 * k : 6 * k + 6]) @ invert_se3(poses[k])))
            for k in range(1, n)
        ]
        new_rho = np.clip(
            rho - (g_d + np.einsum("pi,i->p", H_pd, delta)) / H_dd,
            1.0 / (4 * config.max_depth),
            1.0 / (0.25 * config.min_depth),
        )
        return delta, new_poses, new_rho

    def cost(self, current, rho):
        """Huber's cost, constant beyond the outlier bound (so that making a residual an outlier
        gains nothing), with the depth priors', per row."""
        _, r, _, _, _ = current
        k, ar = self.config.huber, np.minimum(np.abs(r), OUTLIER * self.config.huber)
        d = rho - self.rho_prior
        return (
            float(np.sum(np.where(ar <= k, ar * ar, k * (2 * ar - k))))
            + float(np.sum(self.w_prior * d * d))
        ) / len(r)

    def terms(self, level, poses, rho):
        """Rows in view: (point, residual, Huber weight, d r / d (poses) (m, 6n), d r / d rho),
        or None when fewer than 8 are in view."""
        view = self._in_view(level, poses, rho)
        if view is None:
            return None
        ok, K, Xt, Xh, M, zs = view
        kfs, h = self.keyframes, self.keyframes[0].levels[level].shape[0]
        tg, hs, pid = self.target[ok], self.hostr[ok], self.point[ok]
        images = np.concatenate([kf.levels[level] for kf in kfs])  # keyframe k's rows from k h
        ref = np.concatenate([kf.refs[level][p] for kf, p in zip(kfs, self.picks)])
        u = K[0, 0] * Xt[:, 0] / zs + K[0, 2]
        v = K[1, 1] * Xt[:, 1] / zs + K[1, 2]
        s = sample(images, np.stack([u, v + tg * h], 1))  # intensity, x and y gradient
        r = s[:, 0] - (self.gain[ok] * ref[pid] + self.bias[ok])
        huber = self.config.huber
        ar = np.abs(r)
        wt = np.where(ar <= huber, 1.0, huber / np.maximum(ar, 1e-9))
        wt[ar > OUTLIER * huber] = 0.0
        G = np.empty((len(ok), 3))  # d r / d (target-camera point)
        G[:, 0] = s[:, 1] * K[0, 0] / zs
        G[:, 1] = s[:, 2] * K[1, 1] / zs
        G[:, 2] = -(G[:, 0] * Xt[:, 0] + G[:, 1] * Xt[:, 1]) / zs
        Gh = np.einsum("mi,mij->mj", G, M)  # ... in the host's camera frame
        J = np.zeros((len(ok), self.n, 6))
        rows = np.arange(len(ok))
        J[rows, tg, :3] = G
        J[rows, tg, 3:] = np.cross(Xt, G)
        J[rows, hs, :3] = -Gh
        J[rows, hs, 3:] = -np.cross(Xh, Gh)
        J_rho = -np.sum(Gh * self.rays[pid], 1) / rho[pid] ** 2
        return pid, r, wt, J.reshape(len(ok), 6 * self.n), J_rho

    def _in_view(self, level, poses, rho):
        """The rows whose point falls inside its target keyframe's image at `level`: (their
        indices, the level's intrinsics, the point in the target's and the host's camera frame,
        host -> target rotation, depth), or None when fewer than 8 do."""
        K = self.keyframes[
            0
        ].K.copy()  # index coordinates (core.frames.index_intrinsics) of level 0
        K[:2] /= 2.0**level  # ... of this level, as recon.keyframe.to_level
        h, w = self.keyframes[0].levels[level].shape[:2]
        T_cw = np.stack([invert_se3(T) for T in poses])
        rel = np.einsum("tij,hjk->htik", T_cw, np.stack(poses))  # host camera -> target camera
        M, t = rel[self.hostr, self.target, :3, :3], rel[self.hostr, self.target, :3, 3]
        Xh = self.rays[self.point] / rho[self.point, None]
        Xt = np.einsum("mij,mj->mi", M, Xh) + t
        z = Xt[:, 2]
        zs = np.where(z > 0.1, z, 1.0)
        u = K[0, 0] * Xt[:, 0] / zs + K[0, 2]
        v = K[1, 1] * Xt[:, 1] / zs + K[1, 2]
        ok = np.flatnonzero((z > 0.1) & (u >= 1) & (u < w - 2) & (v >= 1) & (v < h - 2))
        if len(ok) < 8:
            return None
        return ok, K, Xt[ok], Xh[ok], M[ok], zs[ok]
