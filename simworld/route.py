"""The drive's route: a closed polyline through grid nodes, offset into the left lane (the UK
drives on the left, as RobotCar does) and filleted at the corners. World frame: north, east."""

import numpy as np


def left_of(heading):
    """Unit vector to the left of a heading (0 = north, pi/2 = east)."""
    return np.stack([np.sin(heading), -np.cos(heading)], -1)


class Route:
    """Dense points along a closed path, with arc length, heading and curvature."""

    def __init__(self, corners, offset, radius, step=0.25):
        C = np.asarray(corners, np.float64)
        n = len(C)
        d_in = C - np.roll(C, 1, 0)
        d_out = np.roll(C, -1, 0) - C
        h_in = np.arctan2(d_in[:, 1], d_in[:, 0])
        h_out = np.arctan2(d_out[:, 1], d_out[:, 0])
        # offset corners: intersection of the two offset lines (miter)
        pts = []
        for k in range(n):
            li, lo = left_of(h_in[k]), left_of(h_out[k])
            turn = np.angle(np.exp(1j * (h_out[k] - h_in[k])))
            if abs(turn) < 1e-6:
                pts.append((C[k] + offset * lo, None))
                continue
            miter = (li + lo) / (1 + np.dot(li, lo))
            corner = C[k] + offset * miter
            t = radius * np.tan(abs(turn) / 2)
            a = corner - t * np.array([np.cos(h_in[k]), np.sin(h_in[k])])
            # arc centre on the inside of the turn
            side = np.sign(turn)  # +1 = turning right (clockwise seen from above, heading grows)
            centre = a - side * radius * left_of(h_in[k])
            m = max(2, int(np.ceil(abs(turn) * radius / step)))
            ang0 = np.arctan2(*(a - centre)[::-1])
            arc = [
                centre
                + radius * np.array([np.cos(ang0 + turn * i / m), np.sin(ang0 + turn * i / m)])
                for i in range(m + 1)
            ]
            pts.append((arc[0], arc))
        dense = []
        for k in range(n):
            start = pts[k][1][-1] if pts[k][1] is not None else pts[k][0]
            nxt = pts[(k + 1) % n]
            end = nxt[1][0] if nxt[1] is not None else nxt[0]
            L = np.linalg.norm(end - start)
            m = max(1, int(np.ceil(L / step)))
            dense.extend(start + (end - start) * (i / m) for i in range(m))
            if nxt[1] is not None:
                dense.extend(nxt[1][:-1])
        self.xy = np.array(dense)
        seg = np.linalg.norm(np.roll(self.xy, -1, 0) - self.xy, axis=1)
        self.s = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
        self.length = float(seg.sum())
        d = np.roll(self.xy, -1, 0) - np.roll(self.xy, 1, 0)
        self.heading = np.arctan2(d[:, 1], d[:, 0])
        dh = np.angle(np.exp(1j * (np.roll(self.heading, -1) - np.roll(self.heading, 1))))
        self.curvature = dh / np.maximum(1e-6, seg + np.roll(seg, 1))

    def at(self, s):
        """(x, y, heading) at arc length s (wrapping round the loop)."""
        s = np.mod(s, self.length)
        i = np.searchsorted(self.s, s, side="right") - 1
        j = (i + 1) % len(self.xy)
        seg = (self.s[j] if j else self.length) - self.s[i]
        f = (s - self.s[i]) / max(seg, 1e-9)
        xy = self.xy[i] + f * (self.xy[j] - self.xy[i])
        return xy, self.heading[i] + f * np.angle(np.exp(1j * (self.heading[j] - self.heading[i])))

    def project(self, xy, s_hint=None, window=20.0):
        """Arc length and signed lateral offset (left positive) of point xy; searched near
        s_hint."""
        if s_hint is None:
            idx = np.arange(len(self.xy))
        else:  # points within `window` metres of arc length either side of the hint
            i0 = int(np.searchsorted(self.s, np.mod(s_hint, self.length)))
            k = int(window / max(self.length / len(self.xy), 1e-6)) + 1
            idx = np.arange(i0 - k, i0 + k) % len(self.xy)
        d = np.linalg.norm(self.xy[idx] - xy, axis=1)
        i = idx[np.argmin(d)]
        lat = np.dot(np.asarray(xy) - self.xy[i], left_of(self.heading[i]))
        return self.s[i], float(lat)
