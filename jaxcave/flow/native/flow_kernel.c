/* Native CPU kernel of the void-diffusion rule (thesis Paper 5, Eqs. 2-4).
 *
 * One draw period of jaxcave.flow.run_period with backend="native": the same state
 * (padded flat (z, y, x) int32 grid of parcel markers and codes VOID -1, GAP -2,
 * AIR -3, ROCK -4; parcel arrays indexed by marker; void slots; extraction log)
 * and the same rule as the JAX kernel (jaxcave/flow/_kernel.py):
 *   a void at level k moves to one of the 9 cells at k+1 with probability
 *   d_i^-n d50_i^-m / sum over granular candidates (Eq. 4), only if the voids and
 *   gaps in its 3x3x2 neighbourhood number at least the threshold (Eqs. 2-3);
 *   with no granular candidate it leaves as air under air (the surface subsides),
 *   waits if a void in flight is above, else settles as an air gap.
 * Order (the thesis's sequential order): drawpoints in turn draw one cell each
 * (footprint cells in turn); each new void is carried to the top before the next
 * draw; voids blocked by the threshold wait in their slot and are retried, oldest
 * first, after every round of draws until nothing changes.
 *
 * Randomness: xoshiro256** seeded by splitmix64 from a 64-bit seed that the Python
 * side derives from the JAX key per period, so a key reproduces a run.
 *
 * The file is compiled at first use by jaxcave/flow/_native.py (cc -O3 -shared
 * -fPIC) and loaded with ctypes; flow_kernel_impl.h is instantiated for float and
 * double parcel arrays.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define VOID_ (-1)
#define GAP_ (-2)
#define AIR_ (-3)

typedef struct {
  uint64_t s[4];
} rng_t;

static inline uint64_t splitmix64(uint64_t *x) {
  uint64_t z = (*x += 0x9E3779B97F4A7C15ULL);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  return z ^ (z >> 31);
}

static inline uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

static inline uint64_t xoshiro(rng_t *r) {
  uint64_t *s = r->s;
  uint64_t res = rotl(s[1] * 5, 7) * 9, t = s[1] << 17;
  s[2] ^= s[0];
  s[3] ^= s[1];
  s[1] ^= s[2];
  s[0] ^= s[3];
  s[2] ^= t;
  s[3] = rotl(s[3], 45);
  return res;
}

static void rng_seed(rng_t *r, uint64_t seed) {
  for (int i = 0; i < 4; i++) r->s[i] = splitmix64(&seed);
}

/* uniform in [0, 1) with 53 random bits */
static inline double uniform01(rng_t *r) {
  return (double)(xoshiro(r) >> 11) * (1.0 / 9007199254740992.0);
}

typedef struct {
  int64_t slot, birth;
} pend_t;

static int by_birth(const void *a, const void *b) {
  int64_t x = ((const pend_t *)a)->birth, y = ((const pend_t *)b)->birth;
  return (x > y) - (x < y);
}

/* dims layout shared with _native.py */
enum { D_SX, D_SY, D_SZ, D_N, D_A, D_M, D_D, D_F, D_R, D_L, D_THR, D_PERIOD, D_PREF };

#define REAL float
#define SUFFIX f32
#include "flow_kernel_impl.h"
#undef REAL
#undef SUFFIX

#define REAL double
#define SUFFIX f64
#include "flow_kernel_impl.h"
#undef REAL
#undef SUFFIX

int flow_kernel_abi_version(void) { return 2; }
