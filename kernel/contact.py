"""One grain-grain contact: normal, sliding, rolling and twisting modes (docs/model.md §2-§5).

Each mode is its own small function, composed in `contact_forces`. Everything is scalar float64,
so numba keeps it in registers; the parameter vector P is packed by `pack_parameters`.
error_model="numpy": no Python division-by-zero checks in the hot path (they cost ~2x here);
every division is guarded (L > 0, new2 > 0, mag2 > crit²) and Simulation.run checks finiteness.
"""
import math

import numpy as np
from numba import njit
from numba.np.unsafe.ndarray import to_fixed_tuple

# The contact parameters, one table: each entry's name (its index into the parameter vector P,
# as a module constant), the Material fields it reads (tests/test_contact.py holds this against
# pack_parameters by perturbing each field) and its value from (material, dt, drag_time,
# max_overlap_fraction). A switched-off mode gets stiffness 0; yield off gets infinite limits.
# A new entry goes at the end, so the others keep their index.
PARAMETERS = (
    ("R", ("radius",), lambda m, dt, drag, f: m.radius),
    ("MASS", ("mass",), lambda m, dt, drag, f: m.mass),
    ("INERTIA", ("inertia_factor", "mass", "radius"), lambda m, dt, drag, f: m.moment_of_inertia),
    ("KN", ("youngs_modulus", "poisson_ratio", "radius"), lambda m, dt, drag, f: m.hertz_constant),
    ("FADH", ("surface_energy", "radius"), lambda m, dt, drag, f: m.adhesion_force),
    ("DAMP", ("normal_damping",), lambda m, dt, drag, f: m.normal_damping),
    ("REFF", ("radius",), lambda m, dt, drag, f: m.reduced_radius),
    ("KS", ("sliding", "sliding_modulus", "youngs_modulus", "poisson_ratio", "radius", "surface_energy"),
     lambda m, dt, drag, f: m.sliding_stiffness if m.sliding else 0.0),
    ("XS_C", ("tangential_yield", "poisson_ratio", "radius", "surface_energy", "youngs_modulus"),
     lambda m, dt, drag, f: m.sliding_critical_displacement if m.tangential_yield else math.inf),
    ("KR", ("rolling", "rolling_critical_force", "surface_energy"),  # 4 F_c / R_eff: no radius
     lambda m, dt, drag, f: m.rolling_stiffness if m.rolling else 0.0),
    ("XR_C", ("tangential_yield", "rolling_critical_displacement"),
     lambda m, dt, drag, f: m.rolling_critical_displacement if m.tangential_yield else math.inf),
    ("KT", ("twisting", "poisson_ratio", "radius", "surface_energy"),  # G a³: Y cancels
     lambda m, dt, drag, f: m.twisting_stiffness if m.twisting else 0.0),
    ("PHI_C", ("tangential_yield",),
     lambda m, dt, drag, f: m.twisting_critical_angle if m.tangential_yield else math.inf),
    ("DT", (), lambda m, dt, drag, f: dt),
    ("DRAG", (), lambda m, dt, drag, f: 1.0 / drag if drag > 0 else 0.0),
    ("DELTA_MAX", ("radius",), lambda m, dt, drag, f: f * m.radius),
    # viscous damping of the tangential springs (off by default: 0), each mode only when on
    ("ETA_S", ("tangential_damping", "sliding", "sliding_modulus", "youngs_modulus", "poisson_ratio",
               "radius", "surface_energy", "mass", "inertia_factor"),
     lambda m, dt, drag, f: m.sliding_damping if m.sliding else 0.0),
    ("ETA_R", ("tangential_damping", "rolling", "rolling_critical_force", "surface_energy", "mass",
               "inertia_factor"),  # √(2 k_r I) / R_eff: the radius cancels
     lambda m, dt, drag, f: m.rolling_damping if m.rolling else 0.0),
    ("ETA_T", ("tangential_damping", "twisting", "poisson_ratio", "radius", "surface_energy", "mass",
               "inertia_factor"),
     lambda m, dt, drag, f: m.twisting_damping if m.twisting else 0.0),
)
N_PARAMS = len(PARAMETERS)
# the indices as module constants R = 0, MASS = 1, ... (numba reads them as compile-time constants)
globals().update({name: index for index, (name, _, _) in enumerate(PARAMETERS)})


N_SPRING = 7  # a contact's spring state, carried from step to step: ξ_s[3], ξ_r[3], φ


def pack_parameters(material, dt, drag_time=0.0, max_overlap_fraction=0.1):
    """Material → P, entry by entry of PARAMETERS.

    drag_time > 0 adds the relaxation drag F = −m v/τ_d, τ = −I ω/τ_d (docs/model.md §7.3).
    max_overlap_fraction: an overlap beyond this fraction of r flags a numerical failure.
    """
    return np.array([value(material, dt, drag_time, max_overlap_fraction)
                     for _, _, value in PARAMETERS], dtype=np.float64)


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
    def clip(hx, hy, hz, limit):
        """h scaled back along its direction to |h| = limit where longer (never reset to zero)."""
        mag2 = hx * hx + hy * hy + hz * hz
        if mag2 > limit * limit:
            scale = limit / math.sqrt(mag2)
            hx *= scale
            hy *= scale
            hz *= scale
        return hx, hy, hz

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
        return clip(sx + ux * dt, sy + uy * dt, sz + uz * dt, crit)  # the yield: truncated to crit

    @jit
    def damped(fx, fy, fz, gx, gy, gz, limit):
        """f + g (a spring's force and its viscous part), scaled back to |f + g| = limit if above."""
        return clip(fx + gx, fy + gy, fz + gz, limit)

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
            if P[ETA_S] > 0.0:  # + η_s v_t, the sum capped at the yield force k_s ξ_s,crit
                ftx, fty, ftz = damped(ftx, fty, ftz, P[ETA_S] * vtx, P[ETA_S] * vty,
                                       P[ETA_S] * vtz, P[KS] * P[XS_C])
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
            if P[ETA_R] > 0.0:  # pseudo-force k_r ξ_r + η_r v_R, capped at k_r ξ_r,crit
                gx, gy, gz = damped(P[KR] * s3, P[KR] * s4, P[KR] * s5, P[ETA_R] * urx,
                                    P[ETA_R] * ury, P[ETA_R] * urz, P[KR] * P[XR_C])
                cx = -reff * (ny * gz - nz * gy)
                cy = -reff * (nz * gx - nx * gz)
                cz = -reff * (nx * gy - ny * gx)
            tix += cx
            tiy += cy
            tiz += cz
            tjx -= cx
            tjy -= cy
            tjz -= cz

        # twisting: φ += (ω_i − ω_j)·n dt; torque on i = −k_t φ n
        if P[KT] > 0.0:
            twist = (wix - wjx) * nx + (wiy - wjy) * ny + (wiz - wjz) * nz
            s6 = min(max(s6 + twist * dt, -P[PHI_C]), P[PHI_C])
            k = -P[KT] * s6
            if P[ETA_T] > 0.0:  # − η_t φ', the sum capped at k_t φ_crit
                limit = P[KT] * P[PHI_C]
                k = min(max(k - P[ETA_T] * twist, -limit), limit)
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
    p = to_fixed_tuple(P, N_PARAMS)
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
