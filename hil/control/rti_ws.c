/* The predictive step with daqp started from the previous solve's working set (hil/control/rti.py).

   Appended by hil.control.rti to the CasADi-generated C of HIL_RTI_lin (the condensed QP) and HIL_RTI_post
   (U_new and the KKT residual), which define HIL_RTI, HIL_NU, HIL_NX, HIL_NPAR and HIL_NTHETA above; the
   whole file is one CasADi external (the API of CasADi's generated code), loaded with casadi.external:

       HIL_RTI_ws(U[nu], x0[nx], P[npar], theta[ntheta], ws[nu], U_prev[nu]) -> (U_new[nu], kkt, ws_new[nu])

   ws: the working set, one entry per bound: -1 active at its lower bound, +1 at its upper, 0 inactive;
   U_prev: the U_new of the solve that left ws. ws is a start only when U is U_prev (bit for bit: the caller
   took that solve's trajectory as this one's warm start); otherwise (the first call, a warm start from a
   fallback command, a strategy reset) daqp starts cold, so a run never depends on a working set left by
   anything but its own previous solve. The caller owns both (one buffer per solver) and may pass the same
   buffer as ws and ws_new, and as U_prev and U_new: they are read before anything is written. daqp's workspace is allocated and freed within the call (as CasADi's daqp
   plugin does): no state between calls, nothing shared between threads.

   First, when U is U_prev, the working set ws is checked as this QP's optimum (hil_verify: one Cholesky of
   the free block and the multipliers' signs); when it is, dU is that set's solution and daqp is not called
   (about 10 us of daqp's 13 us saved on exp6, where the set of the last solve still holds in most cycles;
   the answer the same as daqp's to rounding, max |dU| 2.5e-12 over exp6's 2 990 solves). Otherwise:

   Start: every bound marked in ws is put in daqp's initial working set (the ACTIVE and LOWER bits of its
   `sense`, which setup_daqp activates); a bound with lb == ub is an equality, as in CasADi's plugin. A
   working set that does not fit this QP is only a start: daqp's dual active-set iterations drop the
   constraints whose multipliers have the wrong sign and add the violated ones, and the optimum they reach
   is the one of the cold start up to rounding. If a warm start does not end optimal (setup refused, cycling,
   iteration limit), the same call solves again from the cold start (every bound inactive, CasADi's start).
   ws_new is daqp's final working set when it ended optimal with a finite residual, else all 0 (the next
   call starts cold). Returns 0; or 1 when the linearisation failed (nothing written) or daqp found no optimum
   from either start (as the in-process step with CasADi's plugin: U_new not written; here kkt = NaN). */

#include <math.h>
#include <daqp/api.h>

#define HIL_CAT_(a, b) a##b
#define HIL_CAT(a, b) HIL_CAT_(a, b)
#define HIL_FN(suffix) HIL_CAT(HIL_RTI, suffix)

int HIL_FN(_lin)(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
int HIL_FN(_lin_work)(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);
int HIL_FN(_post)(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
int HIL_FN(_post_work)(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);

#define HIL_N_IN 6
#define HIL_N_OUT 3
/* H (nu x nu), g, lb, ub, U_lin, dU, lam, and daqp's copies of the bounds (it keeps pointers to them),
   then the Cholesky factor of the free block (nu x nu at most) and its right-hand side */
#define HIL_OWN_W (2 * HIL_NU * HIL_NU + 9 * HIL_NU)

static const casadi_int hil_s_nu[3] = {HIL_NU, 1, 1};
static const casadi_int hil_s_nx[3] = {HIL_NX, 1, 1};
static const casadi_int hil_s_npar[3] = {HIL_NPAR, 1, 1};
static const casadi_int hil_s_ntheta[3] = {HIL_NTHETA, 1, 1};
static const casadi_int hil_s_one[3] = {1, 1, 1};

/* daqp from `start` (0: cold; else the working set in ws); returns daqp's exit flag (< 0: setup failed or
   no optimum), the solution in dU, lam, the final working set in ws_new (when ws_new is not 0). */
static int hil_daqp(double* H, const double* g, const double* lb, const double* ub, double* blo, double* bup,
                    const double* ws, double* dU, double* lam, double* ws_new) {
  int sense[HIL_NU];
  int i, flag;
  DAQPSettings settings;
  DAQPWorkspace work = {0};
  DAQPProblem qp = {0};
  DAQPResult res = {0};
  for (i = 0; i < HIL_NU; ++i) {
    sense[i] = lb[i] == ub[i] ? 5 : 0;  /* ACTIVE + IMMUTABLE: an equality (CasADi's plugin) */
    if (ws && sense[i] == 0) {
      if (ws[i] > 0) sense[i] = ACTIVE;
      else if (ws[i] < 0) sense[i] = ACTIVE + LOWER;
    }
    blo[i] = lb[i];
    bup[i] = ub[i];
  }
  daqp_default_settings(&settings);
  qp.n = HIL_NU;
  qp.m = HIL_NU;
  qp.ms = HIL_NU;
  qp.H = H;
  qp.f = (double*) g;
  qp.A = 0;  /* bounds only (ms = m) */
  qp.blower = blo;
  qp.bupper = bup;
  qp.sense = sense;
  work.settings = &settings;
  res.x = dU;
  res.lam = lam;
  flag = setup_daqp(&qp, &work, 0);
  if (flag >= 0) {
    daqp_solve(&res, &work);
    flag = res.exitflag;
    if (ws_new) {
      for (i = 0; i < HIL_NU; ++i)
        ws_new[i] = flag > 0 && (work.sense[i] & ACTIVE) ? ((work.sense[i] & LOWER) ? -1.0 : 1.0) : 0.0;
    }
  }
  work.settings = 0;  /* ours, on the stack */
  free_daqp_workspace(&work);
  free_daqp_ldp(&work);
  return flag;
}

/* Is the working set ws this QP's optimum? (The check of a primal active-set method: the bounds in ws held
   at their values, the free inputs from H_FF dU_F = -(g_F + H_FA dU_A) by Cholesky, then every free input
   strictly inside its bounds and every held bound's multiplier lam = -(H dU + g) strictly of its side's sign,
   + at an upper, - at a lower bound; an equality's either.) The QP is strictly convex, so these KKT
   conditions make dU the unique optimum, daqp's up to rounding: 1, with dU and lam (0 on the free inputs);
   0 when any fails, the factorisation included (also on a NaN: every comparison with it is false): daqp
   decides then. Costs one Cholesky of the free block (nf^3 / 6 multiply-adds) where daqp's setup factors
   and inverts the whole H before its first iteration. */
static int hil_verify(const double* H, const double* g, const double* lb, const double* ub, const double* ws,
                      double* L, double* rhs, double* dU, double* lam) {
  int F[HIL_NU];
  int nf = 0, i, j, k, a;
  double s, d;
  for (i = 0; i < HIL_NU; ++i) {
    if (lb[i] == ub[i]) dU[i] = lb[i];
    else if (ws[i] > 0) dU[i] = ub[i];
    else if (ws[i] < 0) dU[i] = lb[i];
    else {
      F[nf++] = i;
      dU[i] = 0.0;
    }
  }
  for (a = 0; a < nf; ++a) {  /* -(g_F + H_FA dU_A): dU_F is 0 here */
    i = F[a];
    s = -g[i];
    for (j = 0; j < HIL_NU; ++j) s -= H[i + j * HIL_NU] * dU[j];
    rhs[a] = s;
  }
  for (j = 0; j < nf; ++j) {  /* H_FF = L L^T, L lower triangular (column major, leading dimension nf) */
    s = H[F[j] + F[j] * HIL_NU];
    for (k = 0; k < j; ++k) s -= L[j + k * nf] * L[j + k * nf];
    if (!(s > 0.0)) return 0;
    d = sqrt(s);
    L[j + j * nf] = d;
    for (i = j + 1; i < nf; ++i) {
      s = H[F[i] + F[j] * HIL_NU];
      for (k = 0; k < j; ++k) s -= L[i + k * nf] * L[j + k * nf];
      L[i + j * nf] = s / d;
    }
  }
  for (i = 0; i < nf; ++i) {  /* L y = rhs */
    s = rhs[i];
    for (k = 0; k < i; ++k) s -= L[i + k * nf] * rhs[k];
    rhs[i] = s / L[i + i * nf];
  }
  for (i = nf - 1; i >= 0; --i) {  /* L^T x = y */
    s = rhs[i];
    for (k = i + 1; k < nf; ++k) s -= L[k + i * nf] * rhs[k];
    rhs[i] = s / L[i + i * nf];
  }
  for (a = 0; a < nf; ++a) {
    i = F[a];
    if (!(lb[i] < rhs[a] && rhs[a] < ub[i])) return 0;
    dU[i] = rhs[a];
  }
  for (i = 0; i < HIL_NU; ++i) lam[i] = 0.0;
  for (i = 0, a = 0; i < HIL_NU; ++i) {
    if (a < nf && F[a] == i) {
      ++a;
      continue;
    }
    s = -g[i];
    for (j = 0; j < HIL_NU; ++j) s -= H[i + j * HIL_NU] * dU[j];
    lam[i] = s;
    if (lb[i] == ub[i]) {
      if (s != s) return 0;
    } else if (ws[i] > 0 ? !(s > 0.0) : !(s < 0.0)) {
      return 0;
    }
  }
  return 1;
}

CASADI_SYMBOL_EXPORT int HIL_FN(_ws)(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w,
                                     int mem) {
  double *H = w, *g = H + HIL_NU * HIL_NU, *lb = g + HIL_NU, *ub = lb + HIL_NU, *Ul = ub + HIL_NU;
  double *dU = Ul + HIL_NU, *lam = dU + HIL_NU, *blo = lam + HIL_NU, *bup = blo + HIL_NU;
  double *L = bup + HIL_NU, *rhs = L + HIL_NU * HIL_NU;
  double ws[HIL_NU];
  const double* ws_in = arg[4];
  const double* U_prev = arg[5];
  const casadi_real** a = arg + HIL_N_IN;
  casadi_real** r = res + HIL_N_OUT;
  casadi_real* wr = w + HIL_OWN_W;
  int i, warm = 0, flag;
  int same = ws_in && U_prev;
  for (i = 0; i < HIL_NU; ++i) same = same && arg[0][i] == U_prev[i];  /* NaN: never the same */
  for (i = 0; i < HIL_NU; ++i) {
    ws[i] = same ? ws_in[i] : 0.0;  /* read first: ws_new may be the same buffer */
    warm |= ws[i] != 0.0;
  }
  a[0] = arg[0]; a[1] = arg[1]; a[2] = arg[2]; a[3] = arg[3];
  r[0] = H; r[1] = g; r[2] = lb; r[3] = ub; r[4] = Ul;
  if (HIL_FN(_lin)(a, r, iw, wr, 0)) return 1;
  if (same && hil_verify(H, g, lb, ub, ws, L, rhs, dU, lam)) flag = 1;  /* the last set still optimal */
  else flag = hil_daqp(H, g, lb, ub, blo, bup, warm ? ws : 0, dU, lam, ws);
  if (flag <= 0 && warm) flag = hil_daqp(H, g, lb, ub, blo, bup, 0, dU, lam, ws);  /* the cold start */
  if (flag <= 0) {  /* no optimum: an error as CasADi's plugin returns it (U_new not written), kkt NaN */
    if (res[1]) res[1][0] = NAN;
    if (res[2]) {
      for (i = 0; i < HIL_NU; ++i) res[2][i] = 0.0;
    }
    return 1;
  }
  /* U_new = U_lin + dU and the KKT residual of the QP at (dU, lam): the same Function as the in-process
     step's (rti.kkt_residual) */
  a[0] = H; a[1] = g; a[2] = lb; a[3] = ub; a[4] = Ul; a[5] = dU; a[6] = lam;
  r[0] = res[0]; r[1] = res[1];
  if (HIL_FN(_post)(a, r, iw, wr, 0)) return 1;
  if (res[2]) {  /* a NaN in the QP (daqp may still call it optimal): its working set means nothing */
    int finite = res[1] ? isfinite(res[1][0]) : 1;
    for (i = 0; i < HIL_NU; ++i) res[2][i] = finite ? ws[i] : 0.0;
  }
  return 0;
}

CASADI_SYMBOL_EXPORT casadi_int HIL_FN(_ws_n_in)(void) { return HIL_N_IN; }
CASADI_SYMBOL_EXPORT casadi_int HIL_FN(_ws_n_out)(void) { return HIL_N_OUT; }

CASADI_SYMBOL_EXPORT const char* HIL_FN(_ws_name_in)(casadi_int i) {
  switch (i) {
    case 0: return "U";
    case 1: return "x0";
    case 2: return "P";
    case 3: return "theta";
    case 4: return "ws";
    case 5: return "U_prev";
    default: return 0;
  }
}

CASADI_SYMBOL_EXPORT const char* HIL_FN(_ws_name_out)(casadi_int i) {
  switch (i) {
    case 0: return "U_new";
    case 1: return "kkt";
    case 2: return "ws_new";
    default: return 0;
  }
}

CASADI_SYMBOL_EXPORT const casadi_int* HIL_FN(_ws_sparsity_in)(casadi_int i) {
  switch (i) {
    case 0: return hil_s_nu;
    case 1: return hil_s_nx;
    case 2: return hil_s_npar;
    case 3: return hil_s_ntheta;
    case 4: return hil_s_nu;
    case 5: return hil_s_nu;
    default: return 0;
  }
}

CASADI_SYMBOL_EXPORT const casadi_int* HIL_FN(_ws_sparsity_out)(casadi_int i) {
  switch (i) {
    case 0: return hil_s_nu;
    case 1: return hil_s_one;
    case 2: return hil_s_nu;
    default: return 0;
  }
}

CASADI_SYMBOL_EXPORT int HIL_FN(_ws_work)(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw,
                                          casadi_int* sz_w) {
  casadi_int la, lr, li, lw, pa, pr, pi, pw;
  HIL_FN(_lin_work)(&la, &lr, &li, &lw);
  HIL_FN(_post_work)(&pa, &pr, &pi, &pw);
  *sz_arg = HIL_N_IN + (la > pa ? la : pa);
  *sz_res = HIL_N_OUT + (lr > pr ? lr : pr);
  *sz_iw = li > pi ? li : pi;
  *sz_w = HIL_OWN_W + (lw > pw ? lw : pw);
  return 0;
}
