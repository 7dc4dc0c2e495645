/* Sequential compiled baseline of the void-diffusion rule (thesis Paper 5, Eq. 4).
 *
 * Same grid layout and codes as jaxcave.flow (padded flat (z, y, x) int32 grid of
 * parcel markers; VOID -1, GAP -2, AIR -3, ROCK -4), same rule: a void moves to one
 * of the 9 cells above with probability d^-n d50^-m over granular candidates; with
 * none, it leaves as air under air, else stays as a gap. Order: drawpoints in turn,
 * one cell each, every void carried to the top before the next (threshold 1).
 *
 * A plain loop, as a competent engineer writes it, with the one thing such a loop
 * needs on this grid: consecutive levels are a plane (~120 KB on the mine grid)
 * apart, so every move's three rows of candidates miss the caches, and the next
 * move's reads depend on this move's choice. So at each move the three rows of
 * candidates `ahead` levels above the void (straight up) are prefetched: when the
 * void gets there, some cells of its rows have arrived (the void drifts by at most
 * one cell per level). `ahead` = 0 prefetches nothing. benchmarks/flow.py measures
 * 2, 3 and 4 and uses the best (FLOW_BASELINE_AHEAD). Nothing else: no bookkeeping,
 * no score, no change of layout.
 * Built by benchmarks/flow.py with `cc -O3 -march=native` into benchmarks/_build/.
 */
#include <math.h>
#include <stdint.h>

static inline uint64_t next(uint64_t *s) {
  uint64_t x = *s;
  x ^= x >> 12; x ^= x << 25; x ^= x >> 27;
  *s = x;
  return x * 0x2545F4914F6CDD1DULL;
}

long long flow_draw(int32_t *grid, const float *d50,  /* d50^-m per parcel */ int sx, int sy,
                    const int32_t *dp, int n_dp, int cells_per_dp, double n,
                    double m, uint64_t seed, int64_t *drawn, int ahead) {
  const long plane = (long)sx * sy;
  int up[9];
  double wd[9];
  for (int dy = -1, r = 0; dy <= 1; dy++)
    for (int dx = -1; dx <= 1; dx++, r++) {
      up[r] = sx * sy + dy * sx + dx;
      wd[r] = pow(sqrt(1.0 + dx * dx + dy * dy), -n);
    }
  /* the three rows `ahead` levels up: first and last cell of each (a row of three
     int32 may straddle two cache lines) */
  long pf[6];
  for (int dy = -1, r = 0; dy <= 1; dy++, r += 2) {
    pf[r] = ahead * plane + dy * sx - 1;
    pf[r + 1] = ahead * plane + dy * sx + 1;
  }
  /* near the top the address lies past the grid: a prefetch is a hint and never
     faults (x86, ARM), so no test is spent on that */
  uint64_t s = seed | 1;
  long long moves = 0;
  int64_t nd = 0;
  for (int c = 0; c < cells_per_dp; c++)
    for (int d = 0; d < n_dp; d++) {
      int v = dp[d];
      if (grid[v] < 0) continue; /* exhausted */
      grid[v] = -1;
      nd++;
      for (;;) {
        if (ahead > 0)
          for (int r = 0; r < 6; r++) __builtin_prefetch(grid + v + pf[r]);
        double w[9], tot = 0.0;
        int32_t mk[9];
        for (int r = 0; r < 9; r++) {
          mk[r] = grid[v + up[r]];
          double x = mk[r] >= 0 ? wd[r] : 0.0;
          if (m != 0.0 && mk[r] >= 0) x *= d50[mk[r]]; /* table of d50^-m */
          w[r] = x;
          tot += x;
        }
        if (tot <= 0.0) {
          grid[v] = (mk[4] == -3) ? -3 : -2;
          break;
        }
        double u = (double)(next(&s) >> 11) * (1.0 / 9007199254740992.0) * tot;
        int j = 0;
        double acc = w[0];
        while (j < 8 && (acc <= u || w[j] == 0.0)) acc += w[++j];
        grid[v] = mk[j];
        v += up[j];
        grid[v] = -1;
        moves++;
      }
    }
  *drawn = nd;
  return moves;
}
