/* Random-access latency and throughput of this machine's memory, for
 * docs/performance.md (built and run by benchmarks/flow.py --latency).
 *
 * latency: a dependent chain of loads (each address comes from the previous load)
 *   over a buffer of `bytes`, one random cache line per step: the cost of a move
 *   whose next position depends on the cells it just read.
 * throughput: independent random loads over the same buffer (8 chains interleaved),
 *   the cost when the accesses need not wait for each other.
 * Both with 4 KB pages and with transparent huge pages (madvise), in ns per access.
 */
#define _GNU_SOURCE
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>

static double now(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return t.tv_sec + 1e-9 * t.tv_nsec;
}

static uint64_t rng(uint64_t *s) {
  uint64_t x = *s;
  x ^= x >> 12; x ^= x << 25; x ^= x >> 27;
  *s = x;
  return x * 0x2545F4914F6CDD1DULL;
}

/* out[0]: ns per dependent access, out[1]: ns per independent access */
int mem_latency(int64_t bytes, int huge, int64_t steps, double *out) {
  const int64_t line = 64, n = bytes / line;
  size_t len = (size_t)n * line;
  char *buf = mmap(NULL, len, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
  if (buf == MAP_FAILED) return 1;
  madvise(buf, len, huge ? MADV_HUGEPAGE : MADV_NOHUGEPAGE);
  /* a random cyclic permutation of the lines (Sattolo) */
  int64_t *perm = malloc(sizeof(int64_t) * n);
  if (!perm) return 1;
  for (int64_t i = 0; i < n; i++) perm[i] = i;
  uint64_t s = 88172645463325252ULL;
  for (int64_t i = n - 1; i > 0; i--) {
    int64_t j = (int64_t)(rng(&s) % (uint64_t)i);
    int64_t t = perm[i]; perm[i] = perm[j]; perm[j] = t;
  }
  for (int64_t i = 0; i < n; i++)
    *(int64_t *)(buf + perm[i] * line) = perm[(i + 1) % n] * line;
  free(perm);
  volatile int64_t sink = 0;
  int64_t p = 0;
  double t0 = now();
  for (int64_t i = 0; i < steps; i++) p = *(int64_t *)(buf + p);
  out[0] = (now() - t0) / steps * 1e9;
  sink += p;
  int64_t q[8];
  for (int k = 0; k < 8; k++) q[k] = (int64_t)((uint64_t)k * 7919u % (uint64_t)n) * line;
  t0 = now();
  for (int64_t i = 0; i < steps / 8; i++)
    for (int k = 0; k < 8; k++) q[k] = *(int64_t *)(buf + q[k]);
  out[1] = (now() - t0) / ((steps / 8) * 8) * 1e9;
  for (int k = 0; k < 8; k++) sink += q[k];
  munmap(buf, len);
  return (int)(sink & 0);
}
