"""One grain-grain contact: normal, sliding, rolling and twisting modes (docs/model.md §2-§5).

Each mode is its own small function, composed in `contact_forces`. Everything is scalar float64,
so numba keeps it in registers; the parameter vector P is packed by `pack_parameters`.
error_model="numpy": no Python division-by-zero checks in the hot path (they cost ~2x here);
every division is guarded (L > 0, new2 > 0, mag2 > crit²) and Simulation.run checks finiteness.
"""
import math

import numpy as np
from numba import njit

# indices into the parameter vector P
R, MASS, INERTIA, KN, FADH, DAMP, REFF, KS, XS_C, KR, XR_C, KT, PHI_C, DT, DRAG, DELTA_MAX = range(16)
N_PARAMS = 16


def pack_parameters(material, dt, drag_time=0.0, max_overlap_fraction=0.1):
    """Material → P. A switched-off mode gets stiffness 0; yield off gets infinite limits.

    drag_time > 0 adds the relaxation drag F = −m v/τ_d, τ = −I ω/τ_d (docs/model.md §7.3).
    max_overlap_fraction: an overlap beyond this fraction of r flags a numerical failure.
    """
    m = material
    P = np.zeros(N_PARAMS)
    P[R] = m.radius
    P[MASS] = m.mass
    P[INERTIA] = m.moment_of_inertia
    P[KN] = m.hertz_constant
    P[FADH] = m.adhesion_force
    P[DAMP] = m.normal_damping
    P[REFF] = m.reduced_radius
    P[KS] = m.sliding_stiffness if m.sliding else 0.0
    P[KR] = m.rolling_stiffness if m.rolling else 0.0
    P[KT] = m.twisting_stiffness if m.twisting else 0.0
    inf = math.inf
    P[XS_C] = m.sliding_critical_displacement if m.tangential_yield else inf
    P[XR_C] = m.rolling_critical_displacement if m.tangential_yield else inf
    P[PHI_C] = m.twisting_critical_angle if m.tangential_yield else inf
    P[DT] = dt
    P[DRAG] = 1.0 / drag_time if drag_time > 0 else 0.0
    P[DELTA_MAX] = max_overlap_fraction * m.radius
    return P


def make_contact_functions(jit):
    """The contact's mode functions compiled with `jit`: njit for the CPU kernel (below), or
    cuda.jit(device=True, inline=True) for the GPU path (kernel/gpu.py). One source for both:
    a function under @njit calls the njit versions of its callees, so each target builds its own
    chain from these definitions. Returns (normal_force, spring_update, contact_forces)."""

    @jit
    def normal_force(delta, vn, P):
        """Eq. 1: F_n = k_n δ^{3/2} − F_adh − A √(R_eff δ) v_n, positive repulsive."""
        return P[KN] * delta * math.sqrt(delta) - P[FADH] - P[DAMP] * math.sqrt(P[REFF] * delta) * vn

    @jit
    def spring_update(sx, sy, sz, nx, ny, nz, ux, uy, uz, dt, crit):
        """Rotate a stored spring into the tangent plane keeping its length, add u·dt, yield at crit."""
        old2 = sx * sx + sy * sy + sz * sz
        sn = sx * nx + sy * ny + sz * nz
        sx -= sn * nx
        sy -= sn * ny
        sz -= sn * nz
        new2 = sx * sx + sy * sy + sz * sz
        if new2 > 0.0:
            scale = math.sqrt(old2 / new2)
            sx *= scale
            sy *= scale
            sz *= scale
        sx += ux * dt
        sy += uy * dt
        sz += uz * dt
        mag2 = sx * sx + sy * sy + sz * sz
        if mag2 > crit * crit:
            # truncate along the current direction to the limit (never reset to zero)
            scale = crit / math.sqrt(mag2)
            sx *= scale
            sy *= scale
            sz *= scale
        return sx, sy, sz

    @jit
    def contact_forces(dx, dy, dz, L, vrx, vry, vrz, wix, wiy, wiz, wjx, wjy, wjz,
                       s0, s1, s2, s3, s4, s5, s6, P):
        """Forces of one touching contact (L < 2r). d = x_j − x_i, vr = v_j − v_i.

        s0..s6: the contact's spring state (ξ_s[3], ξ_r[3], φ) before the step. Pure scalar in and
        out, so that `contact_block` can evaluate many contacts side by side in SIMD lanes.
        Returns (force on i [3], torque on i [3], torque on j [3], overlap δ, spring state after
        [7]); the force on j is −(force on i).
        """
        inv = 1.0 / L
        nx = dx * inv
        ny = dy * inv
        nz = dz * inv
        delta = 2.0 * P[R] - L
        arm = 0.5 * L
        dt = P[DT]

        # normal
        vn = vrx * nx + vry * ny + vrz * nz
        fn = normal_force(delta, vn, P)
        fx = -fn * nx
        fy = -fn * ny
        fz = -fn * nz
        tix = 0.0
        tiy = 0.0
        tiz = 0.0
        tjx = 0.0
        tjy = 0.0
        tjz = 0.0

        # sliding: slip of the contact point of j relative to that of i
        if P[KS] > 0.0:
            sx = wix + wjx
            sy = wiy + wjy
            sz = wiz + wjz
            vtx = vrx - vn * nx - arm * (sy * nz - sz * ny)
            vty = vry - vn * ny - arm * (sz * nx - sx * nz)
            vtz = vrz - vn * nz - arm * (sx * ny - sy * nx)
            s0, s1, s2 = spring_update(s0, s1, s2, nx, ny, nz, vtx, vty, vtz, dt, P[XS_C])
            ftx = P[KS] * s0
            fty = P[KS] * s1
            ftz = P[KS] * s2
            fx += ftx
            fy += fty
            fz += ftz
            # τ_i = τ_j = (L/2) n × F_t,i
            cx = arm * (ny * ftz - nz * fty)
            cy = arm * (nz * ftx - nx * ftz)
            cz = arm * (nx * fty - ny * ftx)
            tix += cx
            tiy += cy
            tiz += cz
            tjx += cx
            tjy += cy
            tjz += cz

        # rolling: v_R = R_eff (ω_i − ω_j) × n; torque on i = R_eff n × (−k_r ξ_r)
        if P[KR] > 0.0:
            ox = wix - wjx
            oy = wiy - wjy
            oz = wiz - wjz
            reff = P[REFF]
            urx = reff * (oy * nz - oz * ny)
            ury = reff * (oz * nx - ox * nz)
            urz = reff * (ox * ny - oy * nx)
            s3, s4, s5 = spring_update(s3, s4, s5, nx, ny, nz, urx, ury, urz, dt, P[XR_C])
            k = -P[KR] * reff
            cx = k * (ny * s5 - nz * s4)
            cy = k * (nz * s3 - nx * s5)
            cz = k * (nx * s4 - ny * s3)
            tix += cx
            tiy += cy
            tiz += cz
            tjx -= cx
            tjy -= cy
            tjz -= cz

        # twisting: φ += (ω_i − ω_j)·n dt; torque on i = −k_t φ n
        if P[KT] > 0.0:
            s6 = min(max(s6 + ((wix - wjx) * nx + (wiy - wjy) * ny + (wiz - wjz) * nz) * dt,
                         -P[PHI_C]), P[PHI_C])
            k = -P[KT] * s6
            tix += k * nx
            tiy += k * ny
            tiz += k * nz
            tjx -= k * nx
            tjy -= k * ny
            tjz -= k * nz

        return (fx, fy, fz, tix, tiy, tiz, tjx, tjy, tjz, delta, s0, s1, s2, s3, s4, s5, s6)

    return normal_force, spring_update, contact_forces


# the CPU kernel's: inlined into contact_block, cached with it
normal_force, spring_update, contact_forces = make_contact_functions(
    njit(cache=True, inline="always", error_model="numpy"))


# rows of the contact block's input (d = x_j − x_i, |d|², v_j − v_i, ω_i, ω_j, springs) and
# output (force on i, torque on i, torque on j, overlap, springs after)
BLOCK = 256  # contacts per block: its buffers stay in L1/L2; a power of 2 (columns are masked)
assert BLOCK & (BLOCK - 1) == 0
STRIDE = BLOCK + 8  # distance between rows: not a power of 2, so that a column's 37 rows fall in
                    # different cache sets (2 KB strides put them all in 2 sets of the L1)
IN_D, IN_L2, IN_VR, IN_WI, IN_WJ, IN_S, N_IN = 0, 3, 4, 7, 10, 13, 20
OUT_F, OUT_TI, OUT_TJ, OUT_DELTA, OUT_S, N_OUT = 0, 3, 6, 9, 10, 17


@njit(cache=True, error_model="numpy")
def contact_block(inb, outb, n, P):
    """Contacts 0..n-1 (n <= BLOCK) of a block: contact c's input k is inb[k * STRIDE + c]
    (N_IN rows), its output k goes to outb[k * STRIDE + c] (N_OUT rows).

    Columns are independent, so LLVM evaluates 4 contacts at once in SIMD registers; the
    arithmetic is that of one contact_forces call per column, bit for bit. The row stride is a
    compile-time constant so that LLVM sees that inputs and outputs cannot overlap.
    """
    # the parameters as a tuple: constants in registers, which the stores to outb cannot alias
    p = (P[0], P[1], P[2], P[3], P[4], P[5], P[6], P[7], P[8], P[9], P[10], P[11], P[12], P[13],
         P[14], P[15])
    S = STRIDE
    for c in range(n):
        res = contact_forces(inb[c], inb[S + c], inb[2 * S + c], np.sqrt(inb[3 * S + c]),
                             inb[4 * S + c], inb[5 * S + c], inb[6 * S + c],
                             inb[7 * S + c], inb[8 * S + c], inb[9 * S + c],
                             inb[10 * S + c], inb[11 * S + c], inb[12 * S + c],
                             inb[13 * S + c], inb[14 * S + c], inb[15 * S + c], inb[16 * S + c],
                             inb[17 * S + c], inb[18 * S + c], inb[19 * S + c], p)
        outb[c], outb[S + c], outb[2 * S + c] = res[0], res[1], res[2]
        outb[3 * S + c], outb[4 * S + c], outb[5 * S + c] = res[3], res[4], res[5]
        outb[6 * S + c], outb[7 * S + c], outb[8 * S + c] = res[6], res[7], res[8]
        outb[9 * S + c] = res[9]
        outb[10 * S + c], outb[11 * S + c], outb[12 * S + c] = res[10], res[11], res[12]
        outb[13 * S + c], outb[14 * S + c], outb[15 * S + c] = res[13], res[14], res[15]
        outb[16 * S + c] = res[16]
