"""The numba kernel of the Burton-Miller matrix's regular part, for several wavenumbers in one pass.

bempp-cl assembles the double layer K and the hypersingular W as two dense
operators, one wavenumber at a time: every element pair's geometry (the
distances between its quadrature points, the normals, the surface curls) is
computed twice per wavenumber, and the exponentials once per operator. Here
the regular part of the combination

    -K + eta W,   eta = coupling * i / k,

is summed in one pass over the element pairs, for a run of equally spaced
wavenumbers k_j = k0 + j dk at once: the geometry once, exp(i k_j r) by the
recurrence exp(i k_(j-1) r) exp(i dk r). The quadrature is bempp-cl's (its
regular rule on both triangles, adjacent pairs skipped: they are the singular
part, which bempp-cl's singular assembler supplies), so the sum is bempp-cl's
to rounding.

Conventions are bempp-cl's: exp(-i w t), G = exp(i k r) / (4 pi r), the
double layer's kernel dG/dn_y, the hypersingular in Maue's form
G (curl u . curl v - k^2 (n_x . n_y) u v).
"""

from collections import namedtuple

import numba
import numpy as np

# The kernels' arguments, grouped (numba types a namedtuple field by field):
# each element's geometry and dofs (E elements, Q regular quadrature points):
#   points (E, Q, 3), weights (E, Q) the rule's weights times the integration element, normals (E, 3),
#   curls (E, 3, 3) the surface curl (row) of each basis function, dofs (E, 3) int, multipliers (E, 3)
#   bempp-cl's local multipliers, origins (E, 3) the first vertex, jacobians (E, 3, 2) the edges from it,
#   integration (E,) the integration element, adjacent_ptr / adjacent (int, CSR) the elements that share
#   a vertex with element e, sorted, phi (Q, 3) the basis functions at the regular points, tests (T,) int the
#   test elements whose integrals are summed (all, or the upper half of a body and its image in a floor), rows
#   (E, 3) int the output's row of each element's functions (its dofs, or their rows among the even part's);
Elements = namedtuple("Elements", "points weights normals curls dofs multipliers origins jacobians integration "
                                  "adjacent_ptr adjacent phi tests rows")
# the wavenumbers k0 + j dk (j < the output's first dimension) and the coupling (eta = coupling i / k);
Wavenumbers = namedtuple("Wavenumbers", "k0 dk coupling")
# bempp-cl's singular rule, as _SingularQuadratureRuleInterfaceGalerkin.get_arrays() gives it.
SingularRule = namedtuple("SingularRule", "test_points trial_points weights test_elements trial_elements "
                                          "test_offsets trial_offsets weights_offsets number_of_points")

_INV_4PI = 1.0 / (4.0 * np.pi)
_TWO_PI_HI = 6.283185307179586  # 2 pi in two parts (Cody and Waite): the reduction exact to rounding
_TWO_PI_LO = 2.4492935982947064e-16


@numba.njit(cache=True, fastmath=True, inline="always")
def _cis(x):
    """(cos x, sin x) without branches (so that loops of it vectorise; libm's are calls): x reduced to
    [-pi, pi], Taylor series of a quarter of it (to the 17th power: error 5e-17), doubled twice."""
    n = np.floor(x * (1.0 / _TWO_PI_HI) + 0.5)
    z = 0.25 * ((x - n * _TWO_PI_HI) - n * _TWO_PI_LO)
    z2 = z * z
    s = z * (1.0 - z2 / 6.0 * (1.0 - z2 / 20.0 * (1.0 - z2 / 42.0 * (1.0 - z2 / 72.0 * (1.0 - z2 / 110.0 * (
        1.0 - z2 / 156.0 * (1.0 - z2 / 210.0 * (1.0 - z2 / 272.0))))))))
    c = 1.0 - z2 / 2.0 * (1.0 - z2 / 12.0 * (1.0 - z2 / 30.0 * (1.0 - z2 / 56.0 * (1.0 - z2 / 90.0 * (
        1.0 - z2 / 132.0 * (1.0 - z2 / 182.0 * (1.0 - z2 / 240.0)))))))
    c, s = c * c - s * s, 2.0 * c * s
    return c * c - s * s, 2.0 * c * s


@numba.njit(cache=True, fastmath=True, error_model="numpy")
def burton_miller_regular(mesh, run, out):
    """Add the regular part of -K + eta W at the wavenumbers of `run` to `out` (J, R, N) complex: every pair
    of a test element and an element that share no vertex, by the regular rule on both (:class:`Elements`,
    :class:`Wavenumbers`)."""
    points, weights, normals, curls = mesh.points, mesh.weights, mesh.normals, mesh.curls
    dofs, multipliers, phi, tests, rows = mesh.dofs, mesh.multipliers, mesh.phi, mesh.tests, mesh.rows
    adjacent_ptr, adjacent = mesh.adjacent_ptr, mesh.adjacent
    k0, dk, coupling = run.k0, run.dk, run.coupling
    n_k = out.shape[0]
    n_e, n_q = weights.shape
    n_m = n_q * n_q  # the pairs of quadrature points (p, q), m = p n_q + q
    basis = np.empty((9, n_m))  # phi_a(p) phi_b(q), row a 3 + b
    for p in range(n_q):
        for q in range(n_q):
            for a in range(3):
                for b in range(3):
                    basis[3 * a + b, p * n_q + q] = phi[p, a] * phi[q, b]
    r = np.empty(n_m)
    g0 = np.empty(n_m)
    c0 = np.empty(n_m)
    rc = np.empty(n_m)
    ph_r = np.empty(n_m)
    ph_i = np.empty(n_m)
    st_r = np.empty(n_m)
    st_i = np.empty(n_m)
    val_r = np.empty(n_m)
    val_i = np.empty(n_m)
    cc = np.empty(9)
    ks = np.empty(n_k)
    for j in range(n_k):
        ks[j] = k0 + j * dk
    for i_e in range(len(tests)):
        e = tests[i_e]
        a_lo, a_hi = adjacent_ptr[e], adjacent_ptr[e + 1]
        nxt = a_lo
        for t in range(n_e):
            if nxt < a_hi and adjacent[nxt] == t:
                nxt += 1
                continue
            nn = normals[e, 0] * normals[t, 0] + normals[e, 1] * normals[t, 1] + normals[e, 2] * normals[t, 2]
            for a in range(3):
                for b in range(3):
                    cc[3 * a + b] = curls[e, a, 0] * curls[t, b, 0] + curls[e, a, 1] * curls[t, b, 1] \
                        + curls[e, a, 2] * curls[t, b, 2]
            for p in range(n_q):
                for q in range(n_q):
                    m = p * n_q + q
                    d0 = points[t, q, 0] - points[e, p, 0]
                    d1 = points[t, q, 1] - points[e, p, 1]
                    d2 = points[t, q, 2] - points[e, p, 2]
                    rm = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                    g = weights[e, p] * weights[t, q] * _INV_4PI / rm
                    c = g * (d0 * normals[t, 0] + d1 * normals[t, 1] + d2 * normals[t, 2]) / (rm * rm)
                    r[m], g0[m], c0[m] = rm, g, c
                    rc[m] = rm * c + coupling * nn * g
                    ph_r[m], ph_i[m] = _cis(k0 * rm)
                    st_r[m], st_i[m] = _cis(dk * rm)
            for j in range(n_k):
                k = ks[j]
                sg_r = 0.0
                sg_i = 0.0
                for m in range(n_m):
                    # exp(i k r) times -dG/dn_y - eta k^2 (n_x . n_y) G (weights included): c0 - i k rc
                    pr, pi = ph_r[m], ph_i[m]
                    ai = -k * rc[m]
                    val_r[m] = pr * c0[m] - pi * ai
                    val_i[m] = pr * ai + pi * c0[m]
                    sg_r += pr * g0[m]
                    sg_i += pi * g0[m]
                    ph_r[m] = pr * st_r[m] - pi * st_i[m]
                    ph_i[m] = pr * st_i[m] + pi * st_r[m]
                # eta = coupling i / k: eta sG = coupling (-sg_i + i sg_r) / k
                es_r = -coupling * sg_i / k
                es_i = coupling * sg_r / k
                for a in range(3):
                    for b in range(3):
                        ab = 3 * a + b
                        lr = es_r * cc[ab]
                        li = es_i * cc[ab]
                        for m in range(n_m):
                            lr += val_r[m] * basis[ab, m]
                            li += val_i[m] * basis[ab, m]
                        f = multipliers[e, a] * multipliers[t, b]
                        out[j, rows[e, a], dofs[t, b]] += f * (lr + 1j * li)


@numba.njit(cache=True, fastmath=True, error_model="numpy")
def burton_miller_singular(rule, mesh, run, out):
    """The singular part of -K + eta W (element pairs sharing a vertex) at the wavenumbers of `run`, by
    bempp-cl's singular rule, linear basis functions: `out[j, 9 i + 3 a + b]` for the rule's pair i, test
    function a, trial function b (:class:`SingularRule`, :class:`Elements`, :class:`Wavenumbers`)."""
    test_points, trial_points, quad_weights = rule.test_points, rule.trial_points, rule.weights
    test_elements, trial_elements = rule.test_elements, rule.trial_elements
    test_offsets, trial_offsets = rule.test_offsets, rule.trial_offsets
    weights_offsets, number_of_points = rule.weights_offsets, rule.number_of_points
    origins, jacobians, integration = mesh.origins, mesh.jacobians, mesh.integration
    normals, curls = mesh.normals, mesh.curls
    k0, dk, coupling = run.k0, run.dk, run.coupling
    n_k = out.shape[0]
    acc_r = np.empty((n_k, 9))
    acc_i = np.empty((n_k, 9))
    sg_r = np.empty(n_k)
    sg_i = np.empty(n_k)
    x = np.empty(3)
    y = np.empty(3)
    fx = np.empty(3)
    fy = np.empty(3)
    for i in range(len(test_elements)):
        e, t = test_elements[i], trial_elements[i]
        nn = normals[e, 0] * normals[t, 0] + normals[e, 1] * normals[t, 1] + normals[e, 2] * normals[t, 2]
        acc_r[:] = 0.0
        acc_i[:] = 0.0
        sg_r[:] = 0.0
        sg_i[:] = 0.0
        for n in range(number_of_points[i]):
            xs, xt = test_points[0, test_offsets[i] + n], test_points[1, test_offsets[i] + n]
            ys, yt = trial_points[0, trial_offsets[i] + n], trial_points[1, trial_offsets[i] + n]
            for c in range(3):
                x[c] = origins[e, c] + jacobians[e, c, 0] * xs + jacobians[e, c, 1] * xt
                y[c] = origins[t, c] + jacobians[t, c, 0] * ys + jacobians[t, c, 1] * yt
            fx[0], fx[1], fx[2] = 1.0 - xs - xt, xs, xt
            fy[0], fy[1], fy[2] = 1.0 - ys - yt, ys, yt
            d0, d1, d2 = y[0] - x[0], y[1] - x[1], y[2] - x[2]
            r = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            g = quad_weights[weights_offsets[i] + n] * _INV_4PI / r
            c0 = g * (d0 * normals[t, 0] + d1 * normals[t, 1] + d2 * normals[t, 2]) / (r * r)
            rc = r * c0 + coupling * nn * g
            pr, pi = _cis(k0 * r)
            sr, si = _cis(dk * r)
            for j in range(n_k):
                k = k0 + j * dk
                ai = -k * rc
                vr = pr * c0 - pi * ai
                vi = pr * ai + pi * c0
                sg_r[j] += pr * g
                sg_i[j] += pi * g
                for a in range(3):
                    for b in range(3):
                        acc_r[j, 3 * a + b] += vr * fx[a] * fy[b]
                        acc_i[j, 3 * a + b] += vi * fx[a] * fy[b]
                pr, pi = pr * sr - pi * si, pr * si + pi * sr
        jj = integration[e] * integration[t]
        for j in range(n_k):
            k = k0 + j * dk
            es_r = -coupling * sg_i[j] / k
            es_i = coupling * sg_r[j] / k
            for a in range(3):
                for b in range(3):
                    cc = curls[e, a, 0] * curls[t, b, 0] + curls[e, a, 1] * curls[t, b, 1] \
                        + curls[e, a, 2] * curls[t, b, 2]
                    ab = 3 * a + b
                    out[j, 9 * i + ab] = jj * ((acc_r[j, ab] + es_r * cc) + 1j * (acc_i[j, ab] + es_i * cc))
