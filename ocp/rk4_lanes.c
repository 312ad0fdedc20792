/* RK4 steps of a model on OCP_LANES stages at once, with their Jacobian by the chain rule.
 *
 * The model enters through two generated vector functions (ocp/rk4.py writes them, and the
 * configuration block in front of this file):
 *   rk4_f_v  (x, u, p) -> f            the right-hand side, OCP_LANES stages per vector;
 *   rk4_jf_v (x, u, p) -> (f, A)       and A = df/d(x, u[, p]), its nonzeros in the CCS order
 *                                      of rk4_a_colptr / rk4_a_row (the p columns where
 *                                      RK4_NPD = RK4_NP, for the sensitivities by the
 *                                      parameters; RK4_NPD = 0 without).
 * Everything that was structure in a flattened step is a run-time argument here: the number
 * of sub-steps, the step length (one per lane) and whether the derivative by the step length
 * is wanted. So one compiled model serves every horizon, interval count and sub-step count.
 *
 * Step of length h made of m sub-steps of length s = h / m (as ocp.integrators.make_step):
 *   k1 = f(x), k2 = f(x + s/2 k1), k3 = f(x + s/2 k2), k4 = f(x + s k3),
 *   x+ = x + s (k1 + 2 k2 + 2 k3 + k4) / 6,
 * and J = d x / d(x0, u, h[, p]), NX x (NX + NU + 1 + RK4_NPD), propagated through the same
 * stages (ocp.integrators.rk4_step_jacobian): dk = A_x dx + A_u du + A_p dp, d s / d h = 1 / m.
 * Jacobians are row-major (a row's columns side by side, for the chain rule's inner loop);
 * each element is a vector of OCP_LANES stages.
 */

#define RK4_NZ (RK4_NX + RK4_NU + 1 + RK4_NPD) /* columns of J: x0, u, h[, p] */

/* The loops below are small and hot: optimise them fully whatever the unit's flags (the
 * model's straight-line code before this is compiled at the caller's level). */
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("O3")
#endif

HIDDEN int ocp_rk4_work(void) { return RK4_WORK; }

/* k = f(xa); with ja (NX x ncol, rows of stride RK4_NZ), also
 * jk = A_x ja + [0, A_u, 0, A_p] (A_p where ncol = RK4_NZ). */
static void rk4_eval(const rti_v* restrict xa, const rti_v* u, const rti_v* p,
                     const rti_v* restrict ja, int ncol, rti_v* restrict k,
                     rti_v* restrict jk, rti_v* restrict a, rti_v* restrict w) {
  const rti_v* arg[3] = {xa, u, p};
  if (!ja) {
    rti_v* res[1] = {k};
    rk4_f_v(arg, res, w);
    return;
  }
  rti_v* res[2] = {k, a};
  rk4_jf_v(arg, res, w);
  for (int i = 0; i < RK4_NX * RK4_NZ; ++i) jk[i] = RTI_V(0.0);
  for (int j = 0; j < RK4_NX; ++j) {
    const rti_v* restrict src = ja + j * RK4_NZ;
    for (int e = rk4_a_colptr[j]; e < rk4_a_colptr[j + 1]; ++e) {
      rti_v* restrict dst = jk + rk4_a_row[e] * RK4_NZ;
      const rti_v av = a[e];
      for (int c = 0; c < ncol; ++c) dst[c] += av * src[c];
    }
  }
  for (int j = 0; j < RK4_NU; ++j)
    for (int e = rk4_a_colptr[RK4_NX + j]; e < rk4_a_colptr[RK4_NX + j + 1]; ++e)
      jk[rk4_a_row[e] * RK4_NZ + RK4_NX + j] += a[e];
  if (ncol == RK4_NZ)
    for (int j = 0; j < RK4_NPD; ++j)
      for (int e = rk4_a_colptr[RK4_NX + RK4_NU + j]; e < rk4_a_colptr[RK4_NX + RK4_NU + j + 1];
           ++e)
        jk[rk4_a_row[e] * RK4_NZ + RK4_NX + RK4_NU + 1 + j] += a[e];
}

/* col[r * RK4_NZ] += c * v[r] for the NX rows of one column */
static void rk4_col_axpy(rti_v* restrict col, rti_v c, const rti_v* restrict v) {
  for (int r = 0; r < RK4_NX; ++r) col[r * RK4_NZ] += c * v[r];
}

/* out = base + c * v (n vectors) */
static void rk4_axpy(int n, const rti_v* restrict base, rti_v c, const rti_v* restrict v,
                     rti_v* restrict out) {
  for (int i = 0; i < n; ++i) out[i] = base[i] + c * v[i];
}

/* One step of length h (per lane) in `substeps` RK4 sub-steps from x0 with u and p held.
 *   xf  NX                      the state after h;
 *   xs  NX x (substeps - 1)     the states at the ends of the inner sub-steps (or NULL);
 *   J   NX x ncol               d xf / d(x0, u[, h]) (or NULL: no derivatives), row-major
 *                               with rows of RK4_NZ vectors (the last unused without h);
 *   Js  (substeps - 1) blocks like J: d xs_j / d(x0, u[, h]) (or NULL);
 *   ncol = NX + NU (derivatives by x0 and u only) or RK4_NZ (by h, and p with RK4_NPD);
 *   w   ocp_rk4_work() vectors.
 * Returns 0, or 1 for arguments out of range. */
HIDDEN int ocp_rk4_v(const rti_v* x0, const rti_v* u, const rti_v* p, rti_v h, int substeps,
                     int ncol, rti_v* xf, rti_v* xs, rti_v* J, rti_v* Js, rti_v* w) {
  if (substeps < 1 || (J && ncol != RK4_NX + RK4_NU && ncol != RK4_NZ)) return 1;
  rti_v *k1 = w, *k2 = k1 + RK4_NX, *k3 = k2 + RK4_NX, *k4 = k3 + RK4_NX;
  rti_v *xa = k4 + RK4_NX, *xk = xa + RK4_NX, *a = xk + RK4_NX;
  rti_v *j1 = a + RK4_NNZ, *j2 = j1 + RK4_NX * RK4_NZ, *j3 = j2 + RK4_NX * RK4_NZ;
  rti_v *j4 = j3 + RK4_NX * RK4_NZ, *ja = j4 + RK4_NX * RK4_NZ, *jx = ja + RK4_NX * RK4_NZ;
  rti_v* fw = jx + RK4_NX * RK4_NZ;
  const int deriv = J != 0;
  const int nj = RK4_NX * RK4_NZ;
  const int hcol = ncol == RK4_NZ ? RK4_NX + RK4_NU : -1; /* the column of d / dh */
  const rti_v s = h / RTI_V((double)substeps);
  const rti_v s2 = s / RTI_V(2.0), s6 = s / RTI_V(6.0);
  const rti_v dh = RTI_V(1.0 / (double)substeps); /* d s / d h */
  for (int i = 0; i < RK4_NX; ++i) xk[i] = x0[i];
  if (deriv) {
    for (int i = 0; i < nj; ++i) jx[i] = RTI_V(0.0);
    for (int i = 0; i < RK4_NX; ++i) jx[i * RK4_NZ + i] = RTI_V(1.0);
  }
  for (int m = 0; m < substeps; ++m) {
    rk4_eval(xk, u, p, deriv ? jx : 0, ncol, k1, j1, a, fw);
    rk4_axpy(RK4_NX, xk, s2, k1, xa);
    if (deriv) {
      rk4_axpy(nj, jx, s2, j1, ja);
      if (hcol >= 0) rk4_col_axpy(ja + hcol, RTI_V(0.5) * dh, k1);
    }
    rk4_eval(xa, u, p, deriv ? ja : 0, ncol, k2, j2, a, fw);
    rk4_axpy(RK4_NX, xk, s2, k2, xa);
    if (deriv) {
      rk4_axpy(nj, jx, s2, j2, ja);
      if (hcol >= 0) rk4_col_axpy(ja + hcol, RTI_V(0.5) * dh, k2);
    }
    rk4_eval(xa, u, p, deriv ? ja : 0, ncol, k3, j3, a, fw);
    rk4_axpy(RK4_NX, xk, s, k3, xa);
    if (deriv) {
      rk4_axpy(nj, jx, s, j3, ja);
      if (hcol >= 0) rk4_col_axpy(ja + hcol, dh, k3);
    }
    rk4_eval(xa, u, p, deriv ? ja : 0, ncol, k4, j4, a, fw);
    /* the increment, (k1 + 2 k2 + 2 k3 + k4) / 6, kept in k1 */
    for (int i = 0; i < RK4_NX; ++i)
      k1[i] = (k1[i] + RTI_V(2.0) * k2[i] + RTI_V(2.0) * k3[i] + k4[i]) / RTI_V(6.0);
    if (deriv) {
      for (int i = 0; i < nj; ++i)
        jx[i] = jx[i] + s6 * (j1[i] + RTI_V(2.0) * j2[i] + RTI_V(2.0) * j3[i] + j4[i]);
      if (hcol >= 0) rk4_col_axpy(jx + hcol, dh, k1);
    }
    for (int i = 0; i < RK4_NX; ++i) xk[i] = xk[i] + s * k1[i];
    if (m < substeps - 1) {
      if (xs)
        for (int i = 0; i < RK4_NX; ++i) xs[m * RK4_NX + i] = xk[i];
      if (deriv && Js)
        for (int i = 0; i < nj; ++i) Js[m * nj + i] = jx[i];
    }
  }
  for (int i = 0; i < RK4_NX; ++i) xf[i] = xk[i];
  if (deriv)
    for (int i = 0; i < nj; ++i) J[i] = jx[i];
  return 0;
}
