/* One draw period, instantiated by flow_kernel.c for REAL = float and double.
 * Arrays are modified in place (the Python side passes fresh copies). */
#define CAT2(a, b) a##_##b
#define CAT(a, b) CAT2(a, b)
#define CELL CAT(cell, SUFFIX)
#define CTX CAT(ctx, SUFFIX)
#define CARRY CAT(carry, SUFFIX)
#define PERIOD_FN CAT(flow_period, SUFFIX)

/* Working grid, one entry per padded position: the marker or code, the parcel's
 * Eq. 4 weight d50^-m (0 for codes) and its distance travelled. A move copies one
 * entry, so the reads and writes of a move stay within the rows the rule reads
 * anyway; reading d50 or writing the parcel arrays by marker instead costs a cache
 * miss per access once the markers are mixed. */
typedef struct {
  int32_t mk;
  float w;
  float lnd; /* ln d50 of the parcel, for the score (d/dm log p) */
  REAL dist;
} CELL;

typedef struct {
  CELL *ws;
  int32_t *slot_pos;
  uint8_t *slot_active;
  int up[9], nb[18];
  double wd[9];
  double logd[9]; /* ln d of each candidate, for the score (d/dn log p) */
  double sc[2];   /* running score [d/dn, d/dm] log p of this period's choices */
  REAL step[9];
  int thr, period, prefetch;
  int64_t plane3;
  int64_t moves;
  rng_t rng;
} CTX;

/* Carry the void of slot s up until it leaves, settles, or must wait.
 * Returns 1 if anything changed, 0 if it could not move at all. */
static int CARRY(CTX *c, int64_t s) {
  CELL *ws = c->ws;
  int64_t v = c->slot_pos[s];
  int changed = 0;
  for (;;) {
    int32_t mk[9];
    double w[9], ld[9], tot = 0.0;
    if (c->prefetch) {
      /* levels ahead are a plane (tens of KB) apart: every move misses cache */
      const CELL *p = ws + v + c->plane3;
      __builtin_prefetch(p + c->up[1] - c->plane3 / 3, 0, 0);
      __builtin_prefetch(p + c->up[4] - c->plane3 / 3, 0, 0);
      __builtin_prefetch(p + c->up[7] - c->plane3 / 3, 0, 0);
    }
    for (int r = 0; r < 9; r++) {
      const CELL *q = ws + v + c->up[r];
      mk[r] = q->mk;
      ld[r] = (double)q->lnd;
      double wr = c->wd[r] * (double)q->w; /* w = 0 for codes */
      w[r] = wr;
      tot += wr;
    }
    if (!(tot > 0.0)) {
      int retire = 0;
      if (mk[4] == AIR_) {
        ws[v].mk = AIR_; /* the free surface subsides */
        retire = 1;
      } else {
        int void_above = 0;
        for (int r = 0; r < 9; r++) void_above |= (mk[r] == VOID_);
        if (!void_above) {
          ws[v].mk = GAP_;
          retire = 1;
        }
      }
      if (retire) {
        c->slot_active[s] = 0;
        changed = 1;
      }
      break;
    }
    if (c->thr > 1) {
      int cnt = 0;
      for (int r = 0; r < 18; r++) {
        int32_t x = ws[v + c->nb[r]].mk;
        cnt += (x == VOID_) | (x == GAP_);
      }
      if (cnt < c->thr) break;
    }
    double u = uniform01(&c->rng) * tot;
    int j = 0, last = 0;
    double acc = 0.0;
    for (j = 0; j < 9; j++) {
      if (w[j] > 0.0) {
        last = j;
        acc += w[j];
        if (acc > u) break;
      }
    }
    if (j == 9) j = last; /* round-off put u on the total */
    {
      /* score of this choice: d/dn log p_j = -ln d_j + E_p[ln d],
       * d/dm log p_j = -ln d50_j + E_p[ln d50] (Eq. 4) */
      double en = 0.0, em = 0.0;
      for (int r = 0; r < 9; r++)
        if (w[r] > 0.0) {
          en += w[r] * c->logd[r];
          em += w[r] * ld[r];
        }
      c->sc[0] += en / tot - c->logd[j];
      c->sc[1] += em / tot - ld[j];
    }
    const int64_t src = v + c->up[j];
    ws[v] = ws[src];
    ws[v].dist += c->step[j];
    v = src;
    ws[v].mk = VOID_;
    ws[v].w = 0.0f;
    c->moves++;
    changed = 1;
  }
  c->slot_pos[s] = (int32_t)v;
  return changed;
}

int PERIOD_FN(int32_t *grid, const int32_t *pmat, const REAL *pdens,
              const REAL *pd50, const REAL *pattr, int32_t *last_moved,
              REAL *distance, int32_t *slot_pos, int32_t *slot_birth,
              uint8_t *slot_active, const int32_t *dp_cells, REAL *owed,
              int32_t *emit_count, REAL *ref, int32_t *log_marker,
              int32_t *log_drawpoint, int32_t *log_period, int32_t *log_count,
              const int64_t *dims, const double *fp, uint64_t seed, REAL *tonnes,
              REAL *by_mat, int32_t *cells, REAL *d50sum, REAL *attrsum,
              int32_t *counters, REAL *score) {
  const int64_t sx = dims[D_SX], sy = dims[D_SY], N = dims[D_N], A = dims[D_A];
  const int64_t M = dims[D_M], D = dims[D_D], F = dims[D_F], R = dims[D_R];
  const int64_t L = dims[D_L], V = D * R;
  const double n = fp[0], m = fp[1], cs = fp[2];
  const REAL cs3 = (REAL)(cs * cs * cs / 1000.0);
  CTX c;
  memset(&c, 0, sizeof c);
  c.slot_pos = slot_pos;
  c.slot_active = slot_active;
  c.thr = (int)dims[D_THR];
  c.period = (int)dims[D_PERIOD];
  c.prefetch = (int)dims[D_PREF];
  c.plane3 = 3 * sx * sy;
  for (int dy = -1, r = 0; dy <= 1; dy++)
    for (int dx = -1; dx <= 1; dx++, r++) {
      double d = sqrt(1.0 + dx * dx + dy * dy); /* in cells: cs cancels in Eq. 4 */
      c.up[r] = (int)(sx * sy + dy * sx + dx);
      c.nb[r] = (int)(dy * sx + dx);
      c.nb[9 + r] = c.up[r];
      c.wd[r] = exp(-n * log(d));
      c.logd[r] = log(d);
      c.step[r] = (REAL)(d * cs);
    }
  rng_seed(&c.rng, seed);
  const int64_t size = sx * sy * dims[D_SZ];
  CELL *ws = (CELL *)malloc((size_t)size * sizeof(CELL));
  pend_t *pend = (pend_t *)malloc((size_t)(V > 0 ? V : 1) * sizeof(pend_t));
  if (!ws || !pend) {
    free(ws);
    free(pend);
    return 1;
  }
  for (int64_t p = 0; p < size; p++) {
    const int32_t x = grid[p];
    ws[p].mk = x;
    ws[p].w = 0.0f;
    ws[p].lnd = 0.0f;
    ws[p].dist = 0;
    if (x >= 0) {
      ws[p].w = m != 0.0 ? (float)exp(-m * log((double)pd50[x])) : 1.0f;
      ws[p].lnd = (float)log((double)pd50[x]);
      ws[p].dist = distance[x];
    }
  }
  c.ws = ws;
  (void)N;
  int64_t np_ = 0;
  for (int64_t s = 0; s < V; s++)
    if (slot_active[s]) {
      pend[np_].slot = s;
      pend[np_].birth = slot_birth[s];
      np_++;
    }
  qsort(pend, (size_t)np_, sizeof(pend_t), by_birth);

  int64_t rounds = 0;
  for (;;) {
    int progress = 0;
    /* a round of draws: each drawpoint owing at least half a cell draws one */
    for (int64_t d = 0; d < D; d++) {
      const int64_t e = emit_count[d];
      int64_t cell = -1;
      for (int64_t f = 0; f < F; f++) {
        int64_t x = dp_cells[d * F + (e + f) % F];
        if (x >= 0 && ws[x].mk >= 0) {
          cell = x;
          break;
        }
      }
      if (cell < 0) continue;
      const int32_t mk = ws[cell].mk;
      const REAL t = pdens[mk] * cs3;
      ref[d] = t;
      const int64_t s = d * R + e % R;
      if (slot_active[s] || !(owed[d] >= (REAL)0.5 * t)) continue;
      owed[d] -= t;
      tonnes[d] += t;
      by_mat[d * M + pmat[mk]] += t;
      cells[d] += 1;
      d50sum[d] += t * pd50[mk];
      for (int64_t a = 0; a < A; a++) attrsum[d * A + a] += t * pattr[a * N + mk];
      const int32_t lc = *log_count;
      if (lc < L) {
        log_marker[lc] = mk;
        log_drawpoint[lc] = (int32_t)d;
        log_period[lc] = c.period;
      }
      *log_count = lc + 1;
      /* the grid holds the start-of-period state: parcels only move down, so one
       * not at its start position moved this period */
      if (grid[cell] != mk) last_moved[mk] = c.period;
      distance[mk] = ws[cell].dist;
      ws[cell].mk = VOID_;
      ws[cell].w = 0.0f;
      slot_pos[s] = (int32_t)cell;
      slot_birth[s] = lc;
      slot_active[s] = 1;
      emit_count[d] = (int32_t)(e + 1);
      progress = 1;
      CARRY(&c, s);
      if (slot_active[s]) {
        pend[np_].slot = s;
        pend[np_].birth = lc;
        np_++;
      }
    }
    /* voids that wait (threshold, void above): retry, oldest first, to a fixpoint */
    for (int changed = np_ > 0; changed;) {
      changed = 0;
      int64_t k = 0;
      for (int64_t i = 0; i < np_; i++) {
        int64_t s = pend[i].slot;
        changed |= CARRY(&c, s);
        if (slot_active[s]) pend[k++] = pend[i];
      }
      np_ = k;
      progress |= changed;
    }
    rounds++;
    if (!progress) break;
  }
  for (int64_t p = 0; p < size; p++) {
    const int32_t x = ws[p].mk;
    if (x >= 0 && x != grid[p]) {
      last_moved[x] = c.period;
      distance[x] = ws[p].dist;
    }
    grid[p] = x;
  }
  score[0] += (REAL)c.sc[0];
  score[1] += (REAL)c.sc[1];
  counters[0] = (int32_t)(rounds < INT32_MAX ? rounds : INT32_MAX);
  counters[1] = (int32_t)(c.moves < INT32_MAX ? c.moves : INT32_MAX);
  free(pend);
  free(ws);
  return 0;
}

#undef CELL
#undef CTX
#undef CARRY
#undef PERIOD_FN
#undef CAT
#undef CAT2
