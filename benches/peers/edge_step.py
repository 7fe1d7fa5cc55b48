"""Peer baselines of `visync bench --peers`: the pinhole edge-step of
`visync bench` written as a strong Python user would, twice.

* ``numba``: ``@njit`` scalar loops, one edge at a time, every scratch
  array preallocated, the 6x6 Cholesky by hand.
* ``numpy``: batched, every edge of the step at once (``einsum``, batched
  ``linalg.solve``).

Both run the same closed loop as the Rust simulator on the same random
leader-following tree (visync_core::tree::random_tree, pinhole, 4 feature
points): render the target's points from the true poses, reconstruct
e_e = (JᵀJ)⁻¹ Jᵀ (f − f̄) (normal equations), the pose law (4.1)/(4.6) with
the feed-forward of V_d, the observer update (three SE(3) exponentials per
edge-step: the left and right factors of the estimate and the plant) and
the metrics (‖x‖², the true edge errors, divergence checks).

Prints one JSON object: ns per edge-step for each peer.
"""

import argparse
import json
import math
import sys
import time

import numpy as np

TETRA = np.array(
    [[0.0, 0.0, 1.0], [0.9428, 0.0, -0.3333], [-0.4714, 0.8165, -0.3333], [-0.4714, -0.8165, -0.3333]]
)
H = 0.001
K_C, K_E = 2.0, 5.0
V_D = np.array([0.1, 0.0, 0.2, 0.0, 0.0, 0.0])
LAMBDA = 1.0


def rodrigues(w):
    th = np.linalg.norm(w)
    k = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if th < 1e-12:
        return np.eye(3) + k
    return np.eye(3) + math.sin(th) / th * k + (1 - math.cos(th)) / th**2 * (k @ k)


def random_tree(n, seed):
    """The tree of visync_core::tree::random_tree (pinhole): same generator."""
    s = ((seed * 0x9E3779B97F4A7C15) & (2**64 - 1)) | 1

    def rnd():
        nonlocal s
        s ^= (s << 13) & (2**64 - 1)
        s ^= s >> 7
        s ^= (s << 17) & (2**64 - 1)
        return (s >> 11) / float(1 << 53)

    offset = np.array([0.0, 0.0, 5.0])
    pos = np.zeros((n, 3))
    rot = np.zeros((n, 3, 3))
    parent = np.zeros(n, dtype=np.int64)
    for i in range(n):
        if i > 0:
            j = int(rnd() * i)
            parent[i] = j
            for a in range(3):
                pos[i, a] = pos[j, a] - offset[a] + (rnd() - 0.5) * 0.5
        r = np.array([(rnd() - 0.5) * 0.2 for _ in range(3)])
        rot[i] = rodrigues(r)
    return pos, rot, parent, offset


# ---------------------------------------------------------------- numba --

def make_numba():
    from numba import njit

    @njit(cache=False, fastmath=False, inline="always")
    def exp_se3(xi, r_out, p_out):
        wx, wy, wz = xi[3], xi[4], xi[5]
        th2 = wx * wx + wy * wy + wz * wz
        if th2 < 1e-8:
            a = 1.0 - th2 / 6.0 + th2 * th2 / 120.0
            b = 0.5 - th2 / 24.0 + th2 * th2 / 720.0
            c = 1.0 / 6.0 - th2 / 120.0 + th2 * th2 / 5040.0
        else:
            th = math.sqrt(th2)
            st, ct = math.sin(th), math.cos(th)
            a = st / th
            b = (1.0 - ct) / th2
            c = (th - st) / (th2 * th)
        # K = hat(w), K² = w wᵀ − th² I
        k = ((0.0, -wz, wy), (wz, 0.0, -wx), (-wy, wx, 0.0))
        ww = (wx, wy, wz)
        for i in range(3):
            for j in range(3):
                k2 = ww[i] * ww[j] - (th2 if i == j else 0.0)
                e = 1.0 if i == j else 0.0
                r_out[i, j] = e + a * k[i][j] + b * k2
        for i in range(3):
            acc = 0.0
            for j in range(3):
                k2 = ww[i] * ww[j] - (th2 if i == j else 0.0)
                e = 1.0 if i == j else 0.0
                acc += (e + b * k[i][j] + c * k2) * xi[j]
            p_out[i] = acc

    @njit(cache=False)
    def step(R, P, ER, EP, parent, d, pts, V, U, ee, ec, scratch, out, m33, v3):
        n = R.shape[0]
        x2 = 0.0
        # Leader: the profile V_d.
        for c in range(6):
            V[0, c] = V_D_[c]
        jtj = scratch[0:36].reshape(6, 6)
        jtr = scratch[36:42]
        blk = scratch[42:54].reshape(2, 6)
        # Preallocated scratch: no allocation inside the step.
        rel_r, xr, tr = m33[0], m33[1], m33[2]
        rel_p, xp, tp = v3[0], v3[1], v3[2]
        xi = scratch[54:60]
        for i in range(1, n):
            j = parent[i]
            # g_ij = g_i⁻¹ g_j (sensor = body frame: identity mount).
            for a in range(3):
                for b in range(3):
                    acc = 0.0
                    for k in range(3):
                        acc += R[i, k, a] * R[j, k, b]
                    rel_r[a, b] = acc
                acc = 0.0
                for k in range(3):
                    acc += R[i, k, a] * (P[j, k] - P[i, k])
                rel_p[a] = acc
            for a in range(36):
                jtj.flat[a] = 0.0
            for a in range(6):
                jtr[a] = 0.0
            valid = True
            for m in range(pts.shape[0]):
                px, py, pz = pts[m, 0], pts[m, 1], pts[m, 2]
                # measured image f
                qx = rel_r[0, 0] * px + rel_r[0, 1] * py + rel_r[0, 2] * pz + rel_p[0]
                qy = rel_r[1, 0] * px + rel_r[1, 1] * py + rel_r[1, 2] * pz + rel_p[1]
                qz = rel_r[2, 0] * px + rel_r[2, 1] * py + rel_r[2, 2] * pz + rel_p[2]
                if not qz > 1e-3:
                    valid = False
                    break
                fu = LAMBDA * qx / qz
                fv = LAMBDA * qy / qz
                # predicted image at the estimate, and its Jacobian
                ex = ER[i, 0, 0] * px + ER[i, 0, 1] * py + ER[i, 0, 2] * pz + EP[i, 0]
                ey = ER[i, 1, 0] * px + ER[i, 1, 1] * py + ER[i, 1, 2] * pz + EP[i, 1]
                ez = ER[i, 2, 0] * px + ER[i, 2, 1] * py + ER[i, 2, 2] * pz + EP[i, 2]
                if not ez > 1e-3:
                    valid = False
                    break
                iz = 1.0 / ez
                s = LAMBDA * iz
                j00, j02 = s, -s * ex * iz
                j11, j12 = s, -s * ey * iz
                for c in range(3):
                    blk[0, c] = j00 * ER[i, 0, c] + j02 * ER[i, 2, c]
                    blk[1, c] = j11 * ER[i, 1, c] + j12 * ER[i, 2, c]
                for r in range(2):
                    a0, a1, a2 = blk[r, 0], blk[r, 1], blk[r, 2]
                    blk[r, 3] = -(a1 * pz - a2 * py)
                    blk[r, 4] = -(a2 * px - a0 * pz)
                    blk[r, 5] = -(a0 * py - a1 * px)
                r0 = fu - s * ex
                r1 = fv - s * ey
                for a in range(6):
                    u0, u1 = blk[0, a], blk[1, a]
                    for b in range(a + 1):
                        jtj[a, b] += u0 * blk[0, b] + u1 * blk[1, b]
                    jtr[a] += u0 * r0 + u1 * r1
            if valid:
                # Cholesky JᵀJ = L Lᵀ in place (lower triangle), then solve.
                ok = True
                for a in range(6):
                    for k in range(a):
                        jtj[a, a] -= jtj[a, k] * jtj[a, k]
                    if not jtj[a, a] > 0.0:
                        ok = False
                        break
                    jtj[a, a] = math.sqrt(jtj[a, a])
                    for b in range(a + 1, 6):
                        acc = jtj[b, a]
                        for k in range(a):
                            acc -= jtj[b, k] * jtj[a, k]
                        jtj[b, a] = acc / jtj[a, a]
                if ok:
                    for a in range(6):
                        acc = jtr[a]
                        for k in range(a):
                            acc -= jtj[a, k] * jtr[k]
                        jtr[a] = acc / jtj[a, a]
                    for a in range(5, -1, -1):
                        acc = jtr[a]
                        for k in range(a + 1, 6):
                            acc -= jtj[k, a] * jtr[k]
                        jtr[a] = acc / jtj[a, a]
                    for a in range(6):
                        ee[i, a] = jtr[a]
                else:
                    for a in range(6):
                        ee[i, a] = 0.0
            else:
                for a in range(6):
                    ee[i, a] = 0.0
            # (4.1): g_c = (I, d)⁻¹ ḡ, e_c = [p_c; sk(R_c)∨]
            pcx, pcy, pcz = EP[i, 0] - d[0], EP[i, 1] - d[1], EP[i, 2] - d[2]
            skx = 0.5 * (ER[i, 2, 1] - ER[i, 1, 2])
            sky = 0.5 * (ER[i, 0, 2] - ER[i, 2, 0])
            skz = 0.5 * (ER[i, 1, 0] - ER[i, 0, 1])
            ec[i, 0], ec[i, 1], ec[i, 2] = pcx, pcy, pcz
            ec[i, 3], ec[i, 4], ec[i, 5] = skx, sky, skz
            # V = k_c Ad_(I,d) e_c + Ad_(I,d) V_d
            for c in range(6):
                xi[c] = K_C * ec[i, c] + V_D_[c]
            wx, wy, wz = xi[3], xi[4], xi[5]
            V[i, 0] = xi[0] + d[1] * wz - d[2] * wy
            V[i, 1] = xi[1] + d[2] * wx - d[0] * wz
            V[i, 2] = xi[2] + d[0] * wy - d[1] * wx
            V[i, 3], V[i, 4], V[i, 5] = wx, wy, wz
            # u = k_e (e_e − Ad_{R_cᵀ} e_c) + V_d
            for c in range(3):
                lin = ER[i, 0, c] * pcx + ER[i, 1, c] * pcy + ER[i, 2, c] * pcz
                ang = ER[i, 0, c] * skx + ER[i, 1, c] * sky + ER[i, 2, c] * skz
                U[i, c] = K_E * (ee[i, c] - lin) + V_D_[c]
                U[i, 3 + c] = K_E * (ee[i, 3 + c] - ang) + V_D_[3 + c]
            for c in range(6):
                x2 += ec[i, c] * ec[i, c] + ee[i, c] * ee[i, c]
            # metrics: true edge error (angle of R_ij, ‖p_ij − d‖, ‖p_ij‖)
            tr_ = rel_r[0, 0] + rel_r[1, 1] + rel_r[2, 2]
            sx = 0.5 * (rel_r[2, 1] - rel_r[1, 2])
            sy = 0.5 * (rel_r[0, 2] - rel_r[2, 0])
            sz = 0.5 * (rel_r[1, 0] - rel_r[0, 1])
            cth = min(1.0, max(-1.0, 0.5 * (tr_ - 1.0)))
            out[i, 0] = math.atan2(math.sqrt(sx * sx + sy * sy + sz * sz), cth)
            dx, dy, dz = rel_p[0] - d[0], rel_p[1] - d[1], rel_p[2] - d[2]
            out[i, 1] = math.sqrt(dx * dx + dy * dy + dz * dz)
            out[i, 2] = math.sqrt(rel_p[0] ** 2 + rel_p[1] ** 2 + rel_p[2] ** 2)
        # advance: ḡ ← exp(−hV) ḡ exp(hu); g ← g exp(hV)
        for i in range(n):
            if i > 0:
                for c in range(6):
                    xi[c] = -H * V[i, c]
                exp_se3(xi, xr, xp)
                for c in range(6):
                    xi[c] = H * U[i, c]
                exp_se3(xi, tr, tp)
                # left ∘ est
                for a in range(3):
                    for b in range(3):
                        rel_r[a, b] = xr[a, 0] * ER[i, 0, b] + xr[a, 1] * ER[i, 1, b] + xr[a, 2] * ER[i, 2, b]
                    rel_p[a] = xr[a, 0] * EP[i, 0] + xr[a, 1] * EP[i, 1] + xr[a, 2] * EP[i, 2] + xp[a]
                # ∘ right
                for a in range(3):
                    for b in range(3):
                        ER[i, a, b] = rel_r[a, 0] * tr[0, b] + rel_r[a, 1] * tr[1, b] + rel_r[a, 2] * tr[2, b]
                    EP[i, a] = rel_r[a, 0] * tp[0] + rel_r[a, 1] * tp[1] + rel_r[a, 2] * tp[2] + rel_p[a]
            for c in range(6):
                xi[c] = H * V[i, c]
            exp_se3(xi, xr, xp)
            for a in range(3):
                for b in range(3):
                    rel_r[a, b] = R[i, a, 0] * xr[0, b] + R[i, a, 1] * xr[1, b] + R[i, a, 2] * xr[2, b]
                rel_p[a] = R[i, a, 0] * xp[0] + R[i, a, 1] * xp[1] + R[i, a, 2] * xp[2] + P[i, a]
            for a in range(3):
                for b in range(3):
                    R[i, a, b] = rel_r[a, b]
                P[i, a] = rel_p[a]
        # divergence checks
        ok = math.isfinite(x2)
        for i in range(n):
            for a in range(3):
                ok = ok and math.isfinite(P[i, a]) and math.isfinite(EP[i, a])
        return x2 if ok else math.nan

    return step


V_D_ = V_D.copy()


def initial_state(n):
    pos, rot, parent, offset = random_tree(n, 7)
    # observer_start = desired: ḡ(0) = (I, d)
    er = np.tile(np.eye(3), (n, 1, 1))
    ep = np.tile(offset, (n, 1))
    return rot.copy(), pos.copy(), er, ep, parent, offset


def slices(step, args, batch, first):
    """A function that runs `step(*args)` on for `seconds`, `batch` steps
    at a time (at least one batch), and returns (seconds taken, steps);
    `step` returns ‖x‖², which must have fallen below `first` (the
    peer's loop converges)."""

    def run(seconds):
        steps = 0
        t0 = time.perf_counter()
        while steps == 0 or time.perf_counter() - t0 < seconds:
            for _ in range(batch):
                x2 = step(*args)
            steps += batch
        dt = time.perf_counter() - t0
        assert x2 < first, "the peer's loop does not converge"
        return dt, steps

    return run


def numba_stepper(n):
    """The numba peer's closed loop on the n-body tree, compiled and at its
    start: a function that steps it on for `seconds` (at least 100 steps)
    and returns (seconds taken, steps); its state carries on from call to
    call, as one long run."""
    step = make_numba()
    R, P, ER, EP, parent, d = initial_state(n)
    V = np.zeros((n, 6))
    U = np.zeros((n, 6))
    ee = np.zeros((n, 6))
    ec = np.zeros((n, 6))
    scratch = np.zeros(64)
    out = np.zeros((n, 3))
    m33, v3 = np.zeros((3, 3, 3)), np.zeros((3, 3))
    args = (R, P, ER, EP, parent, d, TETRA, V, U, ee, ec, scratch, out, m33, v3)
    first = step(*args)  # compiles
    return slices(step, args, 100, first)


def bench_numba(n, seconds):
    dt, steps = numba_stepper(n)(seconds)
    return dt / steps / (n - 1) * 1e9


# ---------------------------------------------------------------- numpy --

def hat_b(w):
    z = np.zeros(w.shape[:-1])
    return np.stack(
        [
            np.stack([z, -w[..., 2], w[..., 1]], -1),
            np.stack([w[..., 2], z, -w[..., 0]], -1),
            np.stack([-w[..., 1], w[..., 0], z], -1),
        ],
        -2,
    )


def exp_se3_b(xi):
    v, w = xi[:, :3], xi[:, 3:]
    th2 = np.einsum("ni,ni->n", w, w)
    th = np.sqrt(th2)
    small = th2 < 1e-8
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1 - th2 / 6 + th2**2 / 120, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th2 / 24 + th2**2 / 720, (1 - np.cos(ths)) / np.where(small, 1.0, th2))
    c = np.where(small, 1 / 6 - th2 / 120 + th2**2 / 5040, (ths - np.sin(ths)) / (np.where(small, 1.0, th2) * ths))
    k = hat_b(w)
    k2 = k @ k
    eye = np.eye(3)
    r = eye + a[:, None, None] * k + b[:, None, None] * k2
    jl = eye + b[:, None, None] * k + c[:, None, None] * k2
    return r, np.einsum("nij,nj->ni", jl, v)


def make_numpy_step(parent, d):
    obs = np.arange(1, len(parent))
    tgt = parent[1:]
    eye6 = np.eye(6)

    def step(R, P, ER, EP):
        Ri, Rj = R[obs], R[tgt]
        rel_r = np.einsum("nki,nkj->nij", Ri, Rj)
        rel_p = np.einsum("nki,nk->ni", Ri, P[tgt] - P[obs])
        q = np.einsum("nij,kj->nki", rel_r, TETRA) + rel_p[:, None, :]
        f = LAMBDA * q[..., :2] / q[..., 2:3]
        er, ep = ER[obs], EP[obs]
        qe = np.einsum("nij,kj->nki", er, TETRA) + ep[:, None, :]
        iz = 1.0 / qe[..., 2]
        s = LAMBDA * iz
        jac = np.zeros(qe.shape[:2] + (2, 3))
        jac[..., 0, 0] = s
        jac[..., 1, 1] = s
        jac[..., 0, 2] = -s * qe[..., 0] * iz
        jac[..., 1, 2] = -s * qe[..., 1] * iz
        a = np.einsum("nkij,njl->nkil", jac, er)
        b = -np.einsum("nkij,kjl->nkil", a, hat_b(TETRA))
        blk = np.concatenate([a, b], -1).reshape(len(obs), -1, 6)
        r = (f - s[..., None] * qe[..., :2]).reshape(len(obs), -1)
        jtj = np.einsum("nki,nkj->nij", blk, blk)
        jtr = np.einsum("nki,nk->ni", blk, r)
        valid = (q[..., 2] > 1e-3).all(1) & (qe[..., 2] > 1e-3).all(1)
        ee = np.linalg.solve(np.where(valid[:, None, None], jtj, eye6), jtr[..., None])[..., 0]
        ee[~valid] = 0.0
        pc = ep - d
        sk = 0.5 * np.stack([er[:, 2, 1] - er[:, 1, 2], er[:, 0, 2] - er[:, 2, 0], er[:, 1, 0] - er[:, 0, 1]], -1)
        ec = np.concatenate([pc, sk], -1)
        xi = K_C * ec + V_D
        w = xi[:, 3:]
        V = np.zeros((len(parent), 6))
        V[0] = V_D
        V[1:, :3] = xi[:, :3] + np.cross(d, w)
        V[1:, 3:] = w
        u = np.empty_like(ec)
        u[:, :3] = K_E * (ee[:, :3] - np.einsum("nji,nj->ni", er, pc)) + V_D[:3]
        u[:, 3:] = K_E * (ee[:, 3:] - np.einsum("nji,nj->ni", er, sk)) + V_D[3:]
        x2 = float((ec**2).sum() + (ee**2).sum())
        # metrics
        srel = 0.5 * np.stack(
            [rel_r[:, 2, 1] - rel_r[:, 1, 2], rel_r[:, 0, 2] - rel_r[:, 2, 0], rel_r[:, 1, 0] - rel_r[:, 0, 1]], -1
        )
        cth = np.clip(0.5 * (np.trace(rel_r, axis1=1, axis2=2) - 1), -1, 1)
        np.arctan2(np.linalg.norm(srel, axis=1), cth)
        np.linalg.norm(rel_p - d, axis=1)
        np.linalg.norm(rel_p, axis=1)
        # advance
        lr, lp = exp_se3_b(-H * V[1:])
        rr, rp = exp_se3_b(H * u)
        mr = lr @ er
        mp = np.einsum("nij,nj->ni", lr, ep) + lp
        ER[1:] = mr @ rr
        EP[1:] = np.einsum("nij,nj->ni", mr, rp) + mp
        gr, gp = exp_se3_b(H * V)
        P[:] = np.einsum("nij,nj->ni", R, gp) + P
        R[:] = R @ gr
        if not (np.isfinite(x2) and np.isfinite(P).all() and np.isfinite(EP).all()):
            return math.nan
        return x2

    return step


def numpy_stepper(n):
    """The numpy peer, as `numba_stepper` (at least 10 steps a call)."""
    R, P, ER, EP, parent, d = initial_state(n)
    step = make_numpy_step(parent, d)
    args = (R, P, ER, EP)
    first = step(*args)
    return slices(step, args, 10, first)


def bench_numpy(n, seconds):
    dt, steps = numpy_stepper(n)(seconds)
    return dt / steps / (n - 1) * 1e9


def versions():
    import numba

    return {"numba_version": numba.__version__, "numpy_version": np.__version__, "python": sys.version.split()[0]}


def serve(n):
    """--serve: both peers built and compiled, then one line on stdin per
    slice, `PEER SECONDS` (PEER: numba or numpy), answered with one JSON
    line {"seconds": …, "steps": …} once the slice has run; each peer's
    state carries on from slice to slice. `visync bench --peers` times its
    own edge-step in the same turns, so that the ratios are of the same
    moments of the machine."""
    peers = {"numba": numba_stepper(n), "numpy": numpy_stepper(n)}
    print(json.dumps({"ready": True, "bodies": n, **versions()}), flush=True)
    for line in sys.stdin:
        if not line.strip():
            continue
        request = line.split()
        try:
            name, seconds = request
            run, seconds = peers[name], float(seconds)
            if not 0.0 <= seconds <= 3600.0:
                raise ValueError
        except (ValueError, KeyError):
            print(f"edge_step.py --serve: bad request {line.strip()!r} (want: numba|numpy SECONDS, 0..3600)", file=sys.stderr)
            return 2
        dt, steps = run(seconds)
        print(json.dumps({"seconds": dt, "steps": steps}), flush=True)
    return 0


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--bodies", type=int, default=101)
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--check", action="store_true", help="numba and numpy agree after 200 steps")
    ap.add_argument("--serve", action="store_true", help="time slices on request (see serve)")
    args = ap.parse_args()
    if args.serve:
        return serve(args.bodies)
    if args.check:
        step_nb = make_numba()
        n = args.bodies
        a = initial_state(n)
        b = [x.copy() for x in a[:4]]
        V, U, ee, ec = (np.zeros((n, 6)) for _ in range(4))
        for _ in range(200):
            step_nb(*a[:4], a[4], a[5], TETRA, V, U, ee, ec, np.zeros(64), np.zeros((n, 3)), np.zeros((3, 3, 3)), np.zeros((3, 3)))
        step_np = make_numpy_step(a[4], a[5])
        for _ in range(200):
            step_np(*b)
        diff = max(float(np.abs(x - y).max()) for x, y in zip(a[:4], b))
        print(json.dumps({"max_difference": diff}))
        return 0 if diff < 1e-9 else 1
    res = {"bodies": args.bodies}
    res["numba_ns_per_edge_step"] = bench_numba(args.bodies, args.seconds)
    res["numpy_ns_per_edge_step"] = bench_numpy(args.bodies, args.seconds)
    res.update(versions())
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
