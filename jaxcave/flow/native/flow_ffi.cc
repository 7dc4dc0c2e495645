// Native CPU kernel of the void-diffusion rule (thesis Paper 5, Eqs. 2-4), an XLA
// typed-FFI custom call (jax.ffi) built as a Python extension module at install.
//
// One draw period of jaxcave.flow.run_period(backend="native") on the FlowState
// arrays themselves: the padded flat (z, y, x) int32 grid of parcel markers and
// codes (VOID -1, GAP -2, AIR -3, ROCK -4), the per-parcel last-moved period and
// distance, the void slots, the extraction log. The rule is the JAX kernel's
// (jaxcave/flow/_kernel.py): a void at level k moves to one of the 9 cells at k+1
// with probability d_i^-n d50_i^-m over the granular candidates (Eq. 4), only if the
// voids and gaps in its 3x3x2 neighbourhood number at least the threshold (Eqs. 2-3);
// with no granular candidate it leaves as air under air (the surface subsides),
// waits if a void in flight is above, else settles as an air gap.
// Processing order (FlowParams.order, docs/flow.md), both orders of the JAX kernel:
// - "sweep" (the default): synchronous sweeps. Every void in flight moves at most
//   once per sweep against the grid as the sweep found it, drawpoints draw on even
//   sweeps, a drawpoint's claim on a cell beats a void's and the older void beats
//   the younger (run_sweeps).
// - "sequential": drawpoints in turn draw one cell each (footprint cells in turn);
//   each new void is carried to the top before the next draw; voids that must wait
//   (threshold, a void in flight above) stay in their slot and are retried, oldest
//   first, after every round of draws until nothing changes.
//
// Why this layout (docs/performance.md): a move is bound by memory latency. In the
// state's grid the level above is a plane (~120 KB) away, so every move of a climbing
// void reads new lines. Both orders therefore work on a transposed copy, z fastest,
// of 8-byte cells (marker, distance gained this period): a void's next reads lie in
// the lines of its last ones, the distance moves with the marker in the same line,
// and the records of the parcels that moved (last-moved period, distance) are booked
// as the copy is written back. The sequential carry with m = 0 draws its proposals
// (d^-n over all 9, taken if granular, else redrawn from Eq. 4: exact) 16 moves
// ahead and prefetches the cell the void will reach, so its reads do not wait on
// each other, and its score reads the mask of granular candidates from a bitmap of
// the grid (1.5 MB on the mine grid: in cache) instead of 9 cells of the working
// copy; with m != 0 it prefetches a line up in the 9 columns around the void;
// a sweep prefetches the cells of the voids a few slots ahead (the voids of a sweep
// are independent).
// d50 enters through a per-worker table of (ln d50, d50^-m) filled at first touch.
//
// Batches (vmap): every argument has either no leading axis or one leading axis of
// size B or 1 (1 = shared by all replicates, e.g. the parcel tables); the B
// replicates run on a pool of threads (JAXCAVE_FLOW_THREADS, default all cores).
//
// Randomness: xoshiro256** seeded by splitmix64 from the 64-bit seed the Python side
// derives from the JAX key per period, so a key reproduces a run.
//
// Score (FlowState.score): per random choice, d/dn and d/dm of log p(chosen), summed
// in double precision (see _native.py).

#include <Python.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#if defined(__SSE2__) && defined(__x86_64__)
#include <emmintrin.h>
#endif
#include <mutex>
#include <sys/mman.h>
#include <string>
#include <thread>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

constexpr int32_t kVoid = -1, kGap = -2, kAir = -3;
constexpr int kAbi = 4;
// FlowParams.order: 0 "sweep" (synchronous sweeps, the JAX kernel's order), 1
// "sequential" (each void carried to the top before the next draw).
constexpr int kOrderSweep = 0, kOrderSequential = 1;

// ---- random numbers -------------------------------------------------------------
struct Rng {
  uint64_t s[4];
  static uint64_t splitmix(uint64_t* x) {
    uint64_t z = (*x += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
  }
  explicit Rng(uint64_t seed) {
    for (auto& x : s) x = splitmix(&seed);
  }
  static uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
  uint64_t next() {
    const uint64_t res = rotl(s[1] * 5, 7) * 9, t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = rotl(s[3], 45);
    return res;
  }
  double uniform() { return (double)(next() >> 11) * (1.0 / 9007199254740992.0); }
};

// ---- arguments --------------------------------------------------------------------
// Inputs 0..kMut-1 are modified (output i aliases input i); the rest are read only.
enum Arg {
  A_GRID, A_LM, A_DIST, A_SPOS, A_SBIRTH, A_SACT, A_EMIT, A_OWED, A_REF, A_LMK,
  A_LDP, A_LPER, A_LCOUNT, A_SCORE, kMut,
  A_PMAT = kMut, A_PDENS, A_PD50, A_PATTR, A_DPC, A_PERIOD, A_SEED, A_NM, kArgs
};
enum Ret { O_TONNES = kMut, O_BYMAT, O_CELLS, O_D50, O_ATTR, O_COUNTERS, kRets };
constexpr int kArgRank[kArgs] = {1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1,
                                 1, 0, 1, 1, 1, 1, 2, 2, 0, 1, 1};
constexpr int kRetRank[kRets] = {1, 1, 1, 1, 1, 1, 1, 1, 1, 1,
                                 1, 1, 0, 1, 1, 2, 1, 1, 2, 1};

struct View {  // one argument: base pointer, bytes per replicate, batch count
  char* p;
  size_t bytes;
  int64_t count;
  ffi::DataType type;
  std::vector<int64_t> dims;  // base dims (no batch axis)
  template <class T>
  T* at(int64_t r) const {
    return reinterpret_cast<T*>(p + (count == 1 ? 0 : r) * bytes);
  }
};

View make_view(void* data, ffi::DataType type, ffi::Span<const int64_t> d, int rank) {
  View v{static_cast<char*>(data), 0, 1, type, {}};
  const int lead = (int)d.size() - rank;
  for (int i = 0; i < lead; i++) v.count *= d[i];
  size_t n = 1;
  for (int i = lead; i < (int)d.size(); i++) {
    v.dims.push_back(d[i]);
    n *= (size_t)d[i];
  }
  v.bytes = n * ffi::ByteWidth(type);
  return v;
}

struct Tab {  // per parcel, filled at first touch: ln d50 and d50^-m (NaN = not yet)
  float lnd, w;
};

// ---- the working grid ---------------------------------------------------------------
// Both orders work on a transposed copy of the state's grid ((z, y, x), x fastest),
// with z fastest (position q = (y sx + x) sz + z of the state's p = (z sy + y) sx + x),
// of 8-byte cells: the marker and the distance its parcel gained this period. A void
// climbs one level per move, so in this layout the 9 cells it reads next lie in the
// cache lines it has just read (8 levels per line) instead of a plane (~120 KB) away;
// in a sweep the voids of one drawpoint, a level or two apart, share lines too; and
// the distance rides in the line of the marker (docs/performance.md).
struct Cell {
  int32_t m;  // marker or code
  float d;    // distance gained this period by the parcel here, m (0: not moved)
};
struct CellGrid {
  Cell* p;
  int32_t& operator[](int64_t i) const { return p[i].m; }
};

struct Problem {  // sizes shared by every replicate of a call
  int64_t sx, sy, sz, size, N, A, M, D, F, R, L;
  int thr;
  int uniform_d50 = -1;  // 1 if the d50 table shared by the batch has one value, 0 if
                         // not, -1 if each replicate has its own (is_uniform)
  int order;  // kOrderSequential or kOrderSweep
  bool score;  // FlowParams.score: book the score (false: the m = 0 carry skips it)
  double cs;
};

template <class T>
bool is_uniform(const T* x, int64_t n) {
  bool same = true;
  for (int64_t i = 1; i < n; i++) same &= (x[i] == x[0]);
  return same;
}

// ---- one replicate -----------------------------------------------------------------
template <class Rp, class Rd>
struct Replicate {
  const Problem& P;
  CellGrid grid;
  int32_t* lm;
  Rd* dist;
  int32_t* spos;
  int32_t* sbirth;
  bool* sact;
  int32_t* emit;
  Rp* owed;
  Rp* ref;
  int32_t *lmk, *ldp, *lper, *lcount;
  Rp* score;
  const int32_t* pmat;
  const Rp* pdens;
  const Rp* pd50;
  const Rp* pattr;
  const int32_t* dpc;
  int32_t period;
  uint64_t seed;
  double n, m;
  Rp *tonnes, *bymat, *d50sum, *attrsum;
  int32_t *cells, *counters;
  Tab* tab;

  int64_t up[9], nb[18];
  // Granularity (grid >= 0) of every cell, one bit per cell in the state's layout
  // ((z, y, x), x fastest), for the d/dn score of the m = 0 sequential carry; null
  // where nothing reads it. bup: the 9 candidates' offsets in that layout.
  uint8_t* bits = nullptr;
  int64_t bup[9];
  double wd[9], lnd9[9];
  float stepf[9];  // metres, added to a moving parcel's cell
  int64_t moves = 0;
  bool uniform_d50 = false;
  double sc_n = 0.0, sc_m = 0.0;

  inline const Tab& table(int32_t mk) {
    Tab& t = tab[mk];
    if (__builtin_expect(t.lnd != t.lnd, 0)) {
      const double l = std::log((double)pd50[mk]);
      t.lnd = (float)l;
      t.w = (float)std::exp(-m * l);
    }
    return t;
  }

  // Positions the void of the current carry moved from, in order, and the
  // candidate it took each time, packed in one 64-bit word (two 32-bit stores read
  // back as one 64-bit load stalled on store forwarding: 5 % of the kernel). A carry
  // moves the void up one level per move, so sz entries suffice.
  std::vector<uint64_t> trail;
  uint64_t* tr = nullptr;
  int64_t ntr = 0;
  static uint64_t pack(int64_t v, int j) { return ((uint64_t)v << 4) | (uint64_t)j; }

  // E_p[ln d] over the granular candidates of each 9-bit mask (m = 0), for the d/dn
  // score: ln d of the only candidate when there is one (its term is then 0).
  double ment[512];
  // moves of the m = 0 carry by mask of granular candidates ([0, 512)) and by the
  // candidate taken ([512, 521))
  int64_t n_mask[521] = {};
  // The d/dn score of the m = 0 carries: sum over moves of ment[mask] - lnd9[j].
  void score_counts() {
    for (unsigned k = 0; k < 512; k++) sc_n += (double)n_mask[k] * ment[k];
    for (int r = 0; r < 9; r++) sc_n -= (double)n_mask[512 + r] * lnd9[r];
  }
  void tabulate_masks() {
    for (unsigned mask = 0; mask < 512; mask++) {
      double tot = 0.0, en = 0.0;
      int nc = 0, only = 0;
      for (int r = 0; r < 9; r++) {
        const double w = (mask >> r) & 1 ? wd[r] : 0.0;
        tot += w;
        en += w * lnd9[r];
        if (w > 0.0) nc++, only = r;
      }
      ment[mask] = nc > 1 ? en / tot : lnd9[only];
    }
  }

  // The d/dm score of each move of the carry for m = 0 with several d50 (their d50
  // is not on the path of the choice, so it is read after the carry, off its chain
  // of dependent reads). The candidates are read back from the grid: the void visits
  // one cell per level, so at move i (void at v, level k) the 8 candidates it did
  // not take are unchanged at level k + 1, and the one it took (j) now lies at v.
  void score_trail() {
    for (int64_t i = 0; i < ntr; i++) {
      const int64_t v = (int64_t)(tr[i] >> 4);
      const int j = (int)(tr[i] & 15);
      int32_t c[9];
      for (int r = 0; r < 9; r++) c[r] = r == j ? grid[v] : grid[v + up[r]];
      score_m0(c, j);
    }
    ntr = 0;
  }

  // d/dm log p_j of one move with m = 0 (candidates c, the one taken j):
  // sum_k p_k ln d50_k - ln d50_j with p_k ~ d_k^-n; 0 when the candidates share
  // one d50 (no logarithm needed).
  void score_m0(const int32_t* c, int j) {
    int nc = 0;
    bool same = true;
    Rp first = 0;
    for (int r = 0; r < 9; r++)
      if (c[r] >= 0) {
        const Rp d = pd50[c[r]];
        if (nc++ == 0) first = d;
        same &= (d == first);
      }
    if (nc < 2 || same) return;
    double tot = 0.0, em = 0.0;
    for (int r = 0; r < 9; r++)
      if (c[r] >= 0) {
        tot += wd[r];
        em += wd[r] * std::log((double)pd50[c[r]]);
      }
    sc_m += em / tot - std::log((double)pd50[c[j]]);
  }

  // Carry the void of slot s up until it leaves, settles, or must wait.
  // Returns true if anything changed.
  bool carry(Rng& rng, int64_t s) {
    if (m != 0.0) return carry_t(rng, s);
    return bits ? carry_m0<true>(rng, s) : carry_m0<false>(rng, s);
  }

  // Inverse-CDF choice among the 9 weights w (total > u >= 0): the first candidate
  // whose running sum exceeds u; the last positive one when round-off put u on the
  // total. A branchy loop on purpose: the processor runs ahead along the predicted
  // choice (a branch-free count measured 2-4x slower, docs/performance.md).
  static inline int choose(const double* w, double u) {
    int last = 0;
    double acc = 0.0;
    for (int j = 0; j < 9; j++) {
      if (w[j] > 0.0) {
        last = j;
        acc += w[j];
        if (acc > u) return j;
      }
    }
    return last;
  }

  // No granular candidate among the 9 cells mk above a void: it leaves as air under
  // air (the free surface subsides), waits under a void in flight (0), else
  // settles as a gap.
  static int32_t retire_code(const int32_t* mk) {
    if (mk[4] == kAir) return kAir;
    for (int r = 0; r < 9; r++)
      if (mk[r] == kVoid) return 0;
    return kGap;
  }

  // retire_code applied now to the void of slot s at v.
  void settle(int64_t s, int64_t v, const int32_t* mk) {
    const int32_t code = retire_code(mk);
    if (code == 0) return;
    grid[v] = code;
    sact[s] = false;
  }

  // The cell drawpoint d draws next: its first granular footprint cell, footprint
  // cells in turn from its emit count; -1 if none.
  int64_t footprint_cell(int64_t d) const {
    const int64_t F = P.F, e = emit[d];
    for (int64_t f = 0; f < F; f++) {
      const int64_t x = dpc[d * F + (e + f) % F];
      if (x >= 0 && grid[x] >= 0) return x;
    }
    return -1;
  }

  // Drawpoint d draws parcel mk (t tonnes): the owed tonnes, the period's
  // accumulators and the extraction log; returns the log index (the void's age).
  int32_t book_draw(int64_t d, int32_t mk, Rp t) {
    const int64_t M = P.M, A = P.A, N = P.N;
    owed[d] -= t;
    tonnes[d] += t;
    bymat[d * M + pmat[mk]] += t;
    cells[d] += 1;
    d50sum[d] += t * pd50[mk];
    for (int64_t a = 0; a < A; a++) attrsum[d * A + a] += t * pattr[a * N + mk];
    const int32_t lc = *lcount;
    if (lc < P.L) {
      lmk[lc] = mk;
      ldp[lc] = (int32_t)d;
      lper[lc] = period;
    }
    *lcount = lc + 1;
    emit[d] += 1;
    return lc;
  }

  // The drawn parcel mk leaves cell x with its records (it moved this period if it
  // gained distance); a void takes its place.
  void leave(int64_t x, int32_t mk) {
    const float gained = grid.p[x].d;
    if (gained > 0.0f) {
      lm[mk] = period;
      dist[mk] += (Rd)gained;
    }
    grid[x] = kVoid;
  }

  // The threshold (Eqs. 2-3): voids and gaps in the 3x3x2 neighbourhood of v.
  bool enough_voids(int64_t v) const {
    int cnt = 0;
    for (int r = 0; r < 18; r++) {
      const int32_t x = grid[v + nb[r]];
      cnt += (x == kVoid) | (x == kGap);
    }
    return cnt >= P.thr;
  }

  // (The carry for m != 0.) The void at v reads one cell in each of the 9 columns
  // around it a level up; a line (8 levels) further up, the same columns are fetched
  // now, so that the lines have arrived when the void gets there (measured on the
  // mine grid, moves per second of a plain loop in this layout: 1.3x those of no
  // prefetch; 4 or 24 levels ahead, or the centre column only, less). A macro, not a
  // function: GCC finds a function that only prefetches free of side effects and
  // deletes the call.
#define JAXCAVE_PREFETCH_COLUMNS(v)                                         \
  do {                                                                      \
    for (int r_ = 0; r_ < 9; r_++) __builtin_prefetch(grid.p + (v) + up[r_] + 8); \
  } while (0)

  // The void at v takes candidate j (parcel x): the parcel moves down into v with
  // the distance it had gained plus this step; returns the void's new position.
  int64_t move(int64_t v, int j, int32_t x) {
    const int64_t src = v + up[j];
    grid.p[v] = Cell{x, grid.p[src].d + stepf[j]};
    grid.p[src].m = kVoid;
    return src;
  }

  // ---- the m = 0 carry: proposals from d^-n, accepted if granular ----------------
  // Eq. 4 with m = 0 is d^-n over the granular candidates: the carry proposes one
  // of all 9 by d^-n (an alias table, one uniform) and takes it if its cell is
  // granular; if not, it draws again from the exact Eq. 4 over the granular ones (a
  // rejection sampler cut after one try: P(j) = w_j / W + (1 - W_g / W) w_j / W_g =
  // w_j / W_g, Paper 5 Eq. 4 exactly). The proposals depend on no cell, so they are
  // drawn kAhead moves before they are used, kept in a ring, and the cell the void
  // will reach if they are all accepted is prefetched: the carry's reads no longer
  // wait on each other (the plain loop's chain of dependent reads, one level per
  // move). A proposal that is never used (the carry ends) stays in the ring for the
  // next carry: nothing that decided the end depended on it.
  static constexpr int kAhead = 16;  // a power of 2
  int ring[kAhead];
  int head = 0;
  bool ring_full = false;
  double aprob[9];  // alias table of d^-n over the 9 candidates (Vose)
  int alias[9];

  void build_alias() {
    double tot = 0.0, q[9];
    for (int r = 0; r < 9; r++) tot += wd[r];
    int small[9], large[9], ns = 0, nl = 0;
    for (int r = 0; r < 9; r++) {
      q[r] = wd[r] * 9.0 / tot;
      alias[r] = r;
      aprob[r] = 1.0;
      (q[r] < 1.0 ? small[ns++] : large[nl++]) = r;
    }
    while (ns > 0 && nl > 0) {
      const int a = small[--ns], b = large[--nl];
      aprob[a] = q[a];
      alias[a] = b;
      q[b] = (q[b] + q[a]) - 1.0;
      (q[b] < 1.0 ? small[ns++] : large[nl++]) = b;
    }
    // what is left has q = 1 up to round-off: always itself
    while (nl > 0) aprob[large[--nl]] = 1.0;
    while (ns > 0) aprob[small[--ns]] = 1.0;
  }
  inline int propose(Rng& rng) {
    const double t = rng.uniform() * 9.0;
    const int i = std::min((int)t, 8);
    return (t - (double)i) < aprob[i] ? i : alias[i];
  }

  // The three granularity bits of the row that starts at bit b of the bitmap (the
  // cells x - 1, x, x + 1 of a row: bits 0, 1, 2); one 2-byte read.
  unsigned row3(int64_t b) const {
    uint16_t w;
    std::memcpy(&w, bits + (b >> 3), 2);
    return (unsigned)(w >> (b & 7)) & 7u;
  }
  // The mask of granular candidates of a void at bit b (bit r for candidate r,
  // r = 3 (dy + 1) + dx + 1): three row reads of the bitmap, which on the mine grid
  // (1.5 MB) stays in the caches, where the 9 cells are 9 lines of the 96 MB working
  // grid.
  unsigned mask_bits(int64_t b) const {
    return row3(b + bup[0]) | row3(b + bup[3]) << 3 | row3(b + bup[6]) << 6;
  }
  void set_bit(int64_t b) { bits[b >> 3] |= (uint8_t)(1u << (b & 7)); }
  void clear_bit(int64_t b) { bits[b >> 3] &= (uint8_t)~(1u << (b & 7)); }

  // Carry for m = 0; with Score, the d/dn score by mask of granular candidates (and
  // for several d50 the trail for the d/dm score), read from the bitmap `bits`
  // (kept equal to grid >= 0: the cell a void leaves gets a parcel, the cell it
  // reaches loses one); without, nothing of it. Either way a move reads the proposed
  // cell only (all 9 to redraw): the moves are the same.
  template <bool Score>
  bool carry_m0(Rng& rng, int64_t s) {
    if (!ring_full) {
      for (int i = 0; i < kAhead; i++) ring[i] = propose(rng);
      ring_full = true;
    }
    int64_t v = spos[s];
    // b: the void's bit in the bitmap (the state's layout)
    int64_t b = Score ? to_state(v, P.sx * P.sy, P.sz) : 0;
    // la: where the void is after the kAhead proposals in the ring, if all are taken
    // (only cells at least a column and a row from either end of the grid are
    // prefetched, with their 9 candidates: the addresses stay in the grid)
    const int64_t lo = up[8] + 1;
    const uint64_t span = (uint64_t)std::max<int64_t>(0, P.size - 2 * lo);
    int64_t la = v;
    for (int i = 0; i < kAhead; i++) {
      la += up[ring[(head + i) & (kAhead - 1)]];
      if ((uint64_t)(la - lo) < span) __builtin_prefetch(grid.p + la);
    }
    int64_t nmv = 0;
    for (;;) {
      const int j0 = ring[head];
      int32_t x = grid[v + up[j0]];
      int32_t mk[9];
      int j = j0;
      if (x < 0) {  // proposal not granular: Eq. 4 over the granular candidates
        double w[9], tot = 0.0;
        for (int r = 0; r < 9; r++) {
          mk[r] = grid[v + up[r]];
          w[r] = mk[r] >= 0 ? wd[r] : 0.0;
          tot += w[r];
        }
        if (!(tot > 0.0)) {
          settle(s, v, mk);  // air: the free surface subsides
          break;
        }
        if (P.thr > 1 && !enough_voids(v)) break;
        j = choose(w, rng.uniform() * tot);
        x = mk[j];
        la += up[j] - up[j0];
      } else if (P.thr > 1 && !enough_voids(v)) {
        break;
      }
      // the proposal is used: the ring takes the next one, and the cell the void
      // reaches kAhead moves on (if every proposal is taken) is fetched now
      const int jn = propose(rng);
      ring[head] = jn;
      head = (head + 1) & (kAhead - 1);
      la += up[jn];
      if ((uint64_t)(la - lo) < span) __builtin_prefetch(grid.p + la);
      if (Score) {  // d/dn log p_j = E_p[ln d] - ln d_j: moves counted by mask and
                    // by j, and summed once after the period (score_counts)
        n_mask[mask_bits(b)]++;
        n_mask[512 + j]++;
        if (!uniform_d50) tr[ntr++] = pack(v, j);
        set_bit(b);  // the parcel x moves down into v
        b += bup[j];
        clear_bit(b);  // the void takes its cell
      }
      v = move(v, j, x);
      nmv++;
    }
    spos[s] = (int32_t)v;
    moves += nmv;
    if (Score && !uniform_d50) score_trail();
    return nmv > 0 || !sact[s];
  }

  // Carry for m != 0: the d50 term (from the per-worker table) is on the path of
  // the choice, and the score is summed per move.
  bool carry_t(Rng& rng, int64_t s) {
    int64_t v = spos[s];
    int64_t nmv = 0;
    for (;;) {
      JAXCAVE_PREFETCH_COLUMNS(v);
      int32_t mk[9];
      double w[9], lnd[9], tot = 0.0;
      int nc = 0;
      for (int r = 0; r < 9; r++) {
        const int32_t x = grid[v + up[r]];
        mk[r] = x;
        w[r] = 0.0;
        lnd[r] = 0.0;
        if (x >= 0) {
          nc++;
          const Tab& t = table(x);
          w[r] = wd[r] * (double)t.w;
          lnd[r] = (double)t.lnd;
        }
        tot += w[r];
      }
      if (!(tot > 0.0)) {
        settle(s, v, mk);  // air: the free surface subsides
        break;
      }
      if (P.thr > 1 && !enough_voids(v)) break;
      const double u = rng.uniform() * tot;
      const int j = choose(w, u);
      if (nc > 1) {  // d log p_j / d(n, m); a single candidate contributes 0
        double en = 0.0, em = 0.0;
        for (int r = 0; r < 9; r++) {
          en += w[r] * lnd9[r];
          em += w[r] * lnd[r];
        }
        sc_n += en / tot - lnd9[j];
        sc_m += em / tot - lnd[j];
      }
      v = move(v, j, mk[j]);
      nmv++;
    }
    spos[s] = (int32_t)v;
    moves += nmv;
    return nmv > 0 || !sact[s];
  }

  // ---- order "sweep": the JAX kernel's synchronous sweeps (docs/flow.md) ---------
  // In each sweep every drawpoint that owes at least half a cell draws one (even
  // sweeps only; footprint cells in turn; its ring slot must be free), and every
  // void in flight makes at most one move, all against the grid as it was at the
  // start of the sweep: the choices (Eq. 4), the threshold counts and the
  // air/gap/wait rule read that grid, then the moves are applied. A drawpoint's
  // claim on a cell beats any void's, and of two voids choosing the same cell the
  // older (smaller extraction index) gets it; the other waits. Sweeps run in chunks
  // of 16 until a chunk changes nothing, as in _kernel.run_period. The law is the
  // JAX kernel's; the random stream is this kernel's. The distance gained moves
  // with the parcel's cell, as in the sequential order; the per-cell claims are a
  // worker's scratch.
  struct Choice {
    int64_t slot, tgt;
    int32_t mt, enc, j;
    bool win;
  };
  std::vector<Choice> choice;
  struct Draw {
    int64_t cell, slot;  // slot: ring slot | drawpoint << 32
    int32_t mk;
    Rp t;
  };
  std::vector<Draw> draw_buf;
  std::vector<int64_t> retire_buf;
  std::vector<int32_t> retire_val_buf;
  int32_t* claim = nullptr;  // per cell: the best claim of this sweep (kFree = none)
  static constexpr int32_t kFree = 0x7F7F7F7F;

  bool sweep(Rng& rng, bool parity) {
    const int64_t D = P.D, R = P.R;
    const int64_t V = D * R;
    const Rp cs3 = (Rp)(P.cs * P.cs * P.cs / 1000.0);
    bool progress = false;
    // --- reads: the draws ---
    std::vector<Draw>& draws = draw_buf;
    draws.clear();
    for (int64_t d = 0; d < D; d++) {
      const int64_t cell = footprint_cell(d);
      if (cell < 0) continue;
      const int32_t mk = grid[cell];
      const Rp t = pdens[mk] * cs3;
      ref[d] = t;
      const int64_t sl = d * R + emit[d] % R;
      if (!parity || sact[sl] || !(owed[d] >= (Rp)0.5 * t)) continue;
      draws.push_back({cell, sl | (d << 32), mk, t});
    }
    // --- reads: every void's choice, against the start-of-sweep grid ---
    choice.clear();
    std::vector<int64_t>& retire = retire_buf;
    std::vector<int32_t>& retire_val = retire_val_buf;
    retire.clear();
    retire_val.clear();
    constexpr int64_t kAhead = 8;  // voids of a sweep are independent: overlap
    for (int64_t sl = 0; sl < V; sl++) {
      if (sl + kAhead < V && sact[sl + kAhead]) {
        const Cell* a = grid.p + spos[sl + kAhead];
        for (int r = 0; r < 9; r++) __builtin_prefetch(a + up[r]);
      }
      if (!sact[sl]) continue;
      const int64_t v = spos[sl];
      int32_t mk[9];
      double w[9], lnd[9], tot = 0.0;
      int nc = 0;
      for (int r = 0; r < 9; r++) {
        const int32_t x = grid[v + up[r]];
        mk[r] = x;
        w[r] = 0.0;
        lnd[r] = 0.0;
        if (x >= 0) {
          nc++;
          if (m != 0.0) {
            const Tab& t = table(x);
            w[r] = wd[r] * (double)t.w;
            lnd[r] = (double)t.lnd;
          } else {
            w[r] = wd[r];
            if (!uniform_d50) lnd[r] = std::log((double)pd50[x]);
          }
        }
        tot += w[r];
      }
      if (!(tot > 0.0)) {  // no granular candidate: air under air, wait, or gap
        const int32_t code = retire_code(mk);
        if (code != 0) {
          retire.push_back(sl);
          retire_val.push_back(code);
        }
        continue;
      }
      if (P.thr > 1 && !enough_voids(v)) continue;
      const double u = rng.uniform() * tot;
      const int j = choose(w, u);
      if (nc > 1) {
        double en = 0.0, em = 0.0;
        for (int r = 0; r < 9; r++) {
          en += w[r] * lnd9[r];
          em += w[r] * lnd[r];
        }
        sc_n += en / tot - lnd9[j];
        if (m != 0.0 || !uniform_d50) sc_m += em / tot - lnd[j];
      }
      const int32_t enc = (int32_t)(sbirth[sl] + INT32_MIN + 1);
      choice.push_back({sl, v + up[j], mk[j], enc, j, false});
    }
    // --- claims: drawpoints first, then the oldest void ---
    // The claims and the cells of the moves are a random access each, into arrays
    // the size of the grid, and independent of each other: the claims loop fetches
    // the claim 64 choices on, the writes the cells 32 choices on (perf had put 12 %
    // of a sweep's samples on each of these two loads; docs/performance.md)
    constexpr size_t kAheadW = 32, kAheadC = 64;  // the claims loop is shorter
    const size_t nc = choice.size();
    for (const Draw& dr : draws) claim[dr.cell] = INT32_MIN;
    for (size_t i = 0; i < nc; i++) {
      if (i + kAheadC < nc) __builtin_prefetch(claim + choice[i + kAheadC].tgt, 1);
      const Choice& c = choice[i];
      claim[c.tgt] = std::min(claim[c.tgt], c.enc);
    }
    for (Choice& c : choice) c.win = claim[c.tgt] == c.enc;
    for (const Draw& dr : draws) claim[dr.cell] = kFree;
    for (const Choice& c : choice) claim[c.tgt] = kFree;
    // --- writes (disjoint: targets and draw cells are granular, voids are not) ---
    for (size_t i = 0; i < nc; i++) {
      if (i + kAheadW < nc) {
        const Choice& a = choice[i + kAheadW];
        __builtin_prefetch(grid.p + a.tgt, 1);
        __builtin_prefetch(grid.p + spos[a.slot], 1);
      }
      const Choice& c = choice[i];
      if (!c.win) continue;
      spos[c.slot] = (int32_t)move(spos[c.slot], c.j, c.mt);  // = c.tgt
      moves++;
      progress = true;
    }
    for (size_t i = 0; i < retire.size(); i++) {
      grid[spos[retire[i]]] = retire_val[i];
      sact[retire[i]] = false;
      progress = true;
    }
    for (const Draw& dr : draws) {
      const int64_t d = dr.slot >> 32, sl = dr.slot & 0xFFFFFFFF;
      const int32_t lc = book_draw(d, dr.mk, dr.t);
      leave(dr.cell, dr.mk);
      spos[sl] = (int32_t)dr.cell;
      sbirth[sl] = lc;
      sact[sl] = true;
      progress = true;
    }
    return progress;
  }

  void run_sweeps(Rng& rng) {
    choice.reserve((size_t)(P.D * P.R));
    int64_t s = 0;
    for (bool chunk = true; chunk;) {  // chunks of 16 sweeps, as the JAX kernel
      chunk = false;
      for (int k = 0; k < 16; k++, s++) chunk |= sweep(rng, s % 2 == 0);
    }
    score[0] = (Rp)((double)score[0] + sc_n);
    score[1] = (Rp)((double)score[1] + sc_m);
    counters[0] = (int32_t)std::min<int64_t>(s, INT32_MAX);
    counters[1] = (int32_t)std::min<int64_t>(moves, INT32_MAX);
  }

  void run() {
    const int64_t sx = P.sx, sy = P.sy, D = P.D, R = P.R;
    const int64_t M = P.M, A = P.A, N = P.N, V = D * R;
    const Rp cs3 = (Rp)(P.cs * P.cs * P.cs / 1000.0);
    // offsets of a step in x, y and z in the working grid (z fastest)
    const int64_t ox = P.sz, oy = P.sz * sx, oz = 1;
    for (int dy = -1, r = 0; dy <= 1; dy++)
      for (int dx = -1; dx <= 1; dx++, r++) {
        const double d = std::sqrt(1.0 + dx * dx + dy * dy);  // cells: cs cancels
        up[r] = oz + dy * oy + dx * ox;
        bup[r] = sx * sy + dy * sx + dx;
        nb[r] = dy * oy + dx * ox;
        nb[9 + r] = up[r];
        wd[r] = std::exp(-n * std::log(d));
        lnd9[r] = std::log(d);
        stepf[r] = (float)(d * P.cs);
      }
    if (m == 0.0)  // a single d50 makes every d/dm term 0: skip reading d50
      uniform_d50 = P.uniform_d50 >= 0 ? P.uniform_d50 == 1 : is_uniform(pd50, N);
    if (m == 0.0) tabulate_masks();
    build_alias();
    trail.resize((size_t)P.sz + 2);
    tr = trail.data();
    Rng rng(seed);
    std::memset(tonnes, 0, sizeof(Rp) * D);
    std::memset(bymat, 0, sizeof(Rp) * D * M);
    std::memset(cells, 0, sizeof(int32_t) * D);
    std::memset(d50sum, 0, sizeof(Rp) * D);
    std::memset(attrsum, 0, sizeof(Rp) * D * A);
    // positions in the state's layout <-> the working grid's (z fastest)
    const int64_t plane = sx * sy, size = P.size;
    std::vector<int32_t> fp((size_t)(D * P.F));
    for (int64_t k = 0; k < D * P.F; k++)
      fp[k] = dpc[k] < 0 ? -1 : (int32_t)to_work(dpc[k], plane, P.sz);
    dpc = fp.data();
    for (int64_t s = 0; s < V; s++)
      if (spos[s] >= 0 && spos[s] < size) spos[s] = (int32_t)to_work(spos[s], plane, P.sz);
    if (P.order == kOrderSweep)
      run_sweeps(rng);
    else
      run_sequential(rng, cs3);
    for (int64_t s = 0; s < V; s++)
      if (spos[s] >= 0 && spos[s] < size) spos[s] = (int32_t)to_state(spos[s], plane, P.sz);
  }

  static int64_t to_work(int64_t p, int64_t plane, int64_t sz) {
    return (p % plane) * sz + p / plane;
  }
  static int64_t to_state(int64_t q, int64_t plane, int64_t sz) {
    return (q % sz) * plane + q / sz;
  }

  // Order "sequential": rounds of draws, each new void carried to the top, waiting
  // voids retried oldest first to a fixpoint, until nothing changes.
  void run_sequential(Rng& rng, Rp cs3) {
    const int64_t D = P.D, R = P.R, V = D * R;

    struct Pend {
      int64_t slot, birth;
    };
    std::vector<Pend> pend;
    pend.reserve((size_t)V);
    for (int64_t s = 0; s < V; s++)
      if (sact[s]) pend.push_back({s, sbirth[s]});
    std::sort(pend.begin(), pend.end(),
              [](const Pend& a, const Pend& b) { return a.birth < b.birth; });

    int64_t rounds = 0;
    for (;;) {
      bool progress = false;
      // a round of draws: each drawpoint owing at least half a cell draws one
      for (int64_t d = 0; d < D; d++) {
        const int64_t cell = footprint_cell(d);
        if (cell < 0) continue;
        const int32_t mk = grid[cell];
        const Rp t = pdens[mk] * cs3;
        ref[d] = t;
        const int64_t s = d * R + emit[d] % R;
        if (sact[s] || !(owed[d] >= (Rp)0.5 * t)) continue;
        const int32_t lc = book_draw(d, mk, t);
        leave(cell, mk);
        if (bits) clear_bit(to_state(cell, P.sx * P.sy, P.sz));
        spos[s] = (int32_t)cell;
        sbirth[s] = lc;
        sact[s] = true;
        progress = true;
        carry(rng, s);
        if (sact[s]) pend.push_back({s, lc});
      }
      // voids that wait (threshold, void above): retry, oldest first, to a fixpoint
      for (bool changed = !pend.empty(); changed;) {
        changed = false;
        size_t k = 0;
        for (size_t i = 0; i < pend.size(); i++) {
          const int64_t s = pend[i].slot;
          changed |= carry(rng, s);
          if (sact[s]) pend[k++] = pend[i];
        }
        pend.resize(k);
        progress |= changed;
      }
      rounds++;
      if (!progress) break;
    }
    // the records of the parcels that moved are booked as the grid is copied back
    // (unstage)
    if (m == 0.0) score_counts();
    score[0] = (Rp)((double)score[0] + sc_n);
    score[1] = (Rp)((double)score[1] + sc_m);
    counters[0] = (int32_t)std::min<int64_t>(rounds, INT32_MAX);
    counters[1] = (int32_t)std::min<int64_t>(moves, INT32_MAX);
  }
};

// Scratch memory of a worker: the working copy of the grid (its cells), the sweep's
// per-cell claims and the d50 table, in transparent huge pages
// where the system allows (madvise): the moves read them at random over tens of
// MB, and huge pages spare most TLB misses there (XLA's buffers are not in huge pages,
// numpy's, which the plain C loop uses, are). Kept between calls in a pool, so a
// batch reuses them.
struct Scratch {
  void* p = nullptr;
  size_t bytes = 0;
  Scratch() = default;
  Scratch(const Scratch&) = delete;
  Scratch& operator=(const Scratch&) = delete;
  Scratch(Scratch&& o) noexcept : p(o.p), bytes(o.bytes) { o.p = nullptr, o.bytes = 0; }
  Scratch& operator=(Scratch&& o) noexcept {
    std::swap(p, o.p);
    std::swap(bytes, o.bytes);
    return *this;
  }
  ~Scratch() {
    if (p) munmap(p, bytes);
  }
  bool reserve(size_t want) {  // at least `want` bytes; false if out of memory
    if (bytes >= want) return true;
    if (p) munmap(p, bytes);
    p = nullptr;
    bytes = 0;
    const size_t huge = size_t(2) << 20;
    const size_t n = (want + huge - 1) / huge * huge;
    void* q = mmap(nullptr, n, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
    if (q == MAP_FAILED) return false;
#ifdef MADV_HUGEPAGE
    madvise(q, n, MADV_HUGEPAGE);
#endif
    p = q;
    bytes = n;
    return true;
  }
};
struct Worker {
  Scratch grid, claims, tab, bits;
};

// The bitmap of the state's grid (bit p: st[p] >= 0, a parcel), 8 cells a byte in
// order, for Replicate::bits; 8 bytes of zeros after it, so that a 2-byte read
// of the last row stays inside.
size_t bits_bytes(int64_t size) { return (size_t)(size + 7) / 8 + 8; }
void pack_bits(const int32_t* st, int64_t size, uint8_t* bits) {
  const int64_t full = size / 8;
  for (int64_t i = 0; i < full; i++) {
    const int32_t* c = st + 8 * i;
    unsigned byte = 0;
    for (int k = 0; k < 8; k++) byte |= (unsigned)(c[k] >= 0) << k;
    bits[i] = (uint8_t)byte;
  }
  std::memset(bits + full, 0, bits_bytes(size) - (size_t)full);
  for (int64_t p = 8 * full; p < size; p++)
    if (st[p] >= 0) bits[p >> 3] |= (uint8_t)(1u << (p & 7));
}

std::mutex g_pool_mu;
std::vector<Worker> g_pool;

int n_threads(int64_t batch) {
  int n = (int)std::thread::hardware_concurrency();
  if (const char* e = std::getenv("JAXCAVE_FLOW_THREADS")) {
    const int k = std::atoi(e);
    if (k > 0) n = k;
  }
  return (int)std::max<int64_t>(1, std::min<int64_t>(n, batch));
}

// The state's grid [sz][plane] (x fastest) transposed into cells [plane][sz] (z
// fastest), nothing moved yet. By strips of 16 columns: the strip's levels (one cache
// line each of the state's grid) stay in cache while its columns are written in turn,
// each one sequential stream; the stores bypass the caches where the processor allows
// (the carry reads the cells much later, at random).
constexpr int64_t kStrip = 16;
void stage_cells(const Problem& P, const int32_t* st, Cell* c) {
  const int64_t plane = P.sx * P.sy, sz = P.sz;
  for (int64_t p0 = 0; p0 < plane; p0 += kStrip) {
    const int64_t p1 = std::min(p0 + kStrip, plane);
    for (int64_t p = p0; p < p1; p++) {
      Cell* col = c + p * sz;
      for (int64_t z = 0; z < sz; z++) {
#if defined(__SSE2__) && defined(__x86_64__)
        const uint64_t bits = (uint64_t)(uint32_t)st[z * plane + p];  // d = 0.0f
        _mm_stream_si64(reinterpret_cast<long long*>(col + z), (long long)bits);
#else
        col[z] = Cell{st[z * plane + p], 0.0f};
#endif
      }
    }
  }
#if defined(__SSE2__) && defined(__x86_64__)
  _mm_sfence();  // the streamed stores are visible before the carry reads them
#endif
}

// The cells back into the state's grid, and the records of every parcel that moved
// this period (it gained distance): last-moved period and distance travelled. Markers
// number the parcels z fastest too, so down a column the records are written in
// order. (Writing back only the columns that changed would not pay: after one cell
// per drawpoint a third of the mine grid's columns had changed, after 187 all but 2 %.)
template <class Rd>
void unstage_cells(const Problem& P, const Cell* c, int32_t* st, int32_t* lm, Rd* dist,
                   int32_t period) {
  const int64_t plane = P.sx * P.sy, sz = P.sz;
  for (int64_t p0 = 0; p0 < plane; p0 += kStrip) {
    const int64_t p1 = std::min(p0 + kStrip, plane);
    for (int64_t z = 0; z < sz; z++)
      for (int64_t p = p0; p < p1; p++) st[z * plane + p] = c[p * sz + z].m;
    for (int64_t q = p0 * sz; q < p1 * sz; q++) {
      const Cell x = c[q];
      if (x.m >= 0 && x.d > 0.0f) {
        lm[x.m] = period;
        dist[x.m] += (Rd)x.d;
      }
    }
  }
}

template <class Rp, class Rd>
ffi::Error run_batch(const Problem& P0, std::vector<View>& in, std::vector<View>& out,
                     int64_t B) {
  Problem P = P0;
  // one d50 table for the whole batch: whether it has one value is asked once
  bool any_m0 = false;
  for (int64_t r = 0; r < B; r++) any_m0 |= in[A_NM].at<Rp>(r)[1] == 0;
  if (in[A_PD50].count == 1 && any_m0)
    P.uniform_d50 = is_uniform(in[A_PD50].at<Rp>(0), P.N) ? 1 : 0;
  // Outputs alias the modified inputs when XLA could donate them; otherwise copy.
  for (int i = 0; i < kMut; i++)
    if (out[i].p != in[i].p)
      for (int64_t r = 0; r < B; r++)
        std::memcpy(out[i].at<char>(r), in[i].at<char>(r), in[i].bytes);
  const int nt = n_threads(B);
  std::vector<Worker> workers;
  {
    std::lock_guard<std::mutex> lock(g_pool_mu);
    while ((int)workers.size() < nt && !g_pool.empty()) {
      workers.push_back(std::move(g_pool.back()));
      g_pool.pop_back();
    }
  }
  workers.resize(nt);
  std::atomic<bool> oom{false};
  std::atomic<int64_t> next{0};
  auto worker = [&](int t) {
    for (int64_t r; (r = next.fetch_add(1)) < B;) {
      const uint32_t* sd = in[A_SEED].at<uint32_t>(r);
      const Rp* nm = in[A_NM].at<Rp>(r);
      Worker& wk = workers[t];
      Tab* tab = nullptr;
      if (nm[1] != 0) {  // the d50 table, needed only when m != 0
        if (!wk.tab.reserve(sizeof(Tab) * (size_t)P.N)) {
          oom = true;
          return;
        }
        tab = static_cast<Tab*>(wk.tab.p);
        std::memset(tab, 0xFF, sizeof(Tab) * (size_t)P.N);  // all NaN: not filled
      }
      int32_t* const st_grid = out[A_GRID].at<int32_t>(r);
      int32_t* const lm = out[A_LM].at<int32_t>(r);
      Rd* const dist = out[A_DIST].at<Rd>(r);
      // the working grid in huge pages (what the moves touch at random), and for the
      // sweep order the per-cell claims
      if (!wk.grid.reserve(sizeof(Cell) * (size_t)P.size) ||
          (P.order == kOrderSweep && !wk.claims.reserve(sizeof(int32_t) * (size_t)P.size))) {
        oom = true;
        return;
      }
      Cell* const cells = static_cast<Cell*>(wk.grid.p);
      Replicate<Rp, Rd> rep{P,
                            CellGrid{cells},
                            lm,
                            dist,
                            out[A_SPOS].at<int32_t>(r),
                            out[A_SBIRTH].at<int32_t>(r),
                            out[A_SACT].at<bool>(r),
                            out[A_EMIT].at<int32_t>(r),
                            out[A_OWED].at<Rp>(r),
                            out[A_REF].at<Rp>(r),
                            out[A_LMK].at<int32_t>(r),
                            out[A_LDP].at<int32_t>(r),
                            out[A_LPER].at<int32_t>(r),
                            out[A_LCOUNT].at<int32_t>(r),
                            out[A_SCORE].at<Rp>(r),
                            in[A_PMAT].at<int32_t>(r),
                            in[A_PDENS].at<Rp>(r),
                            in[A_PD50].at<Rp>(r),
                            in[A_PATTR].at<Rp>(r),
                            in[A_DPC].at<int32_t>(r),
                            *in[A_PERIOD].at<int32_t>(r),
                            ((uint64_t)sd[0] << 32) | (uint64_t)sd[1],
                            (double)nm[0],
                            (double)nm[1],
                            out[O_TONNES].at<Rp>(r),
                            out[O_BYMAT].at<Rp>(r),
                            out[O_D50].at<Rp>(r),
                            out[O_ATTR].at<Rp>(r),
                            out[O_CELLS].at<int32_t>(r),
                            out[O_COUNTERS].at<int32_t>(r),
                            tab};
      if (P.order == kOrderSweep) {
        rep.claim = static_cast<int32_t*>(wk.claims.p);
        std::memset(rep.claim, 0x7F, sizeof(int32_t) * (size_t)P.size);
      }
      if (P.order == kOrderSequential && P.score && nm[1] == 0) {
        // the score of the m = 0 carry reads granularity from a bitmap
        if (!wk.bits.reserve(bits_bytes(P.size))) {
          oom = true;
          return;
        }
        rep.bits = static_cast<uint8_t*>(wk.bits.p);
        pack_bits(st_grid, P.size, rep.bits);
      }
      stage_cells(P, st_grid, cells);
      rep.run();
      unstage_cells(P, cells, st_grid, lm, dist, *in[A_PERIOD].at<int32_t>(r));
    }
  };
  if (nt == 1) {
    worker(0);
  } else {
    std::vector<std::thread> pool;
    for (int t = 1; t < nt; t++) pool.emplace_back(worker, t);
    worker(0);
    for (auto& th : pool) th.join();
  }
  {
    std::lock_guard<std::mutex> lock(g_pool_mu);
    for (auto& w : workers) g_pool.push_back(std::move(w));
    while (g_pool.size() > std::thread::hardware_concurrency()) g_pool.pop_back();
  }
  if (oom)
    return ffi::Error(ffi::ErrorCode::kResourceExhausted,
                      "native flow kernel: out of memory for its scratch (grid copy, bitmap, d50 table)");
  return ffi::Error::Success();
}

ffi::Error FlowPeriodImpl(ffi::RemainingArgs args, ffi::RemainingRets rets, int64_t sx,
                          int64_t sy, int64_t sz, int64_t threshold, int64_t order,
                          int64_t score, double cell_size) {
  if (args.size() != kArgs || rets.size() != kRets)
    return ffi::Error::InvalidArgument("native flow kernel: wrong number of operands");
  std::vector<View> in, out;
  for (int i = 0; i < kArgs; i++) {
    auto b = args.get<ffi::AnyBuffer>(i);
    if (!b.has_value()) return b.error();
    const int lead = (int)b->dimensions().size() - kArgRank[i];
    if (lead < 0 || lead > 1)
      return ffi::Error::InvalidArgument("native flow kernel: operand " +
                                         std::to_string(i) + " has a wrong rank");
    in.push_back(make_view(b->untyped_data(), b->element_type(), b->dimensions(),
                           kArgRank[i]));
  }
  for (int i = 0; i < kRets; i++) {
    auto b = rets.get<ffi::AnyBuffer>(i);
    if (!b.has_value()) return b.error();
    out.push_back(make_view((*b)->untyped_data(), (*b)->element_type(),
                            (*b)->dimensions(), kRetRank[i]));
  }
  const int64_t B = out[A_GRID].count;
  for (int i = 0; i < kArgs; i++)
    if (in[i].count != 1 && in[i].count != B)
      return ffi::Error::InvalidArgument("native flow kernel: batch sizes differ");
  Problem P;
  P.sx = sx;
  P.sy = sy;
  P.sz = sz;
  P.size = sx * sy * sz;
  P.N = in[A_PMAT].dims[0];
  P.A = in[A_PATTR].dims[0];
  P.M = out[O_BYMAT].dims[1];
  P.D = in[A_DPC].dims[0];
  P.F = in[A_DPC].dims[1];
  P.R = in[A_SPOS].dims[0] / std::max<int64_t>(1, P.D);
  P.L = in[A_LMK].dims[0];
  P.thr = (int)threshold;
  if (order != kOrderSweep && order != kOrderSequential)
    return ffi::Error::InvalidArgument("native flow kernel: unknown order");
  P.order = (int)order;
  P.cs = cell_size;
  P.score = score != 0;
  if (in[A_GRID].dims[0] != P.size)
    return ffi::Error::InvalidArgument("native flow kernel: grid size mismatch");
  const ffi::DataType rp = in[A_PDENS].type, rd = in[A_DIST].type;
  for (int i : {A_OWED, A_REF, A_SCORE, A_PD50, A_PATTR, A_NM})
    if (in[i].type != rp)
      return ffi::Error::InvalidArgument("native flow kernel: mixed float types");
  using T = ffi::DataType;
  if (rp == T::F64 && rd == T::F64) return run_batch<double, double>(P, in, out, B);
  if (rp == T::F64 && rd == T::F32) return run_batch<double, float>(P, in, out, B);
  if (rp == T::F32 && rd == T::F32) return run_batch<float, float>(P, in, out, B);
  if (rp == T::F32 && rd == T::F64) return run_batch<float, double>(P, in, out, B);
  return ffi::Error::InvalidArgument("native flow kernel: float32 or float64 only");
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxcaveFlowPeriod, FlowPeriodImpl,
                              ffi::Ffi::Bind()
                                  .RemainingArgs()
                                  .RemainingRets()
                                  .Attr<int64_t>("sx")
                                  .Attr<int64_t>("sy")
                                  .Attr<int64_t>("sz")
                                  .Attr<int64_t>("threshold")
                                  .Attr<int64_t>("order")
                                  .Attr<int64_t>("score")
                                  .Attr<double>("cell_size"));

// ---- the Python module: hands the handler to jax.ffi.register_ffi_target ----------
static PyObject* py_flow_period(PyObject*, PyObject*) {
  return PyCapsule_New(reinterpret_cast<void*>(JaxcaveFlowPeriod), nullptr, nullptr);
}
static PyObject* py_abi(PyObject*, PyObject*) { return PyLong_FromLong(kAbi); }

static PyMethodDef kMethods[] = {
    {"flow_period", py_flow_period, METH_NOARGS,
     "The XLA FFI handler of one flow period (a PyCapsule)."},
    {"abi_version", py_abi, METH_NOARGS, "Version of the operand layout."},
    {nullptr, nullptr, 0, nullptr}};

static PyModuleDef kModule = {PyModuleDef_HEAD_INIT, "_flow_ffi",
                              "Native flow kernel (XLA FFI handler).", -1, kMethods};

PyMODINIT_FUNC PyInit__flow_ffi(void) { return PyModule_Create(&kModule); }
