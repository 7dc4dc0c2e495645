/* Stand-alone harness of the layout measurements in docs/performance.md ("Results,
 * 2026-12-18"): the plain void-diffusion rule of benchmarks/flow_baseline.c on the
 * mine grid (145 x 205 x 400, 107 drawpoints, n = 4, m = 0, threshold 1), in two grid
 * layouts and with several ways of keeping the distance travelled. Every variant makes
 * the same moves (same random stream, same choices); only the time differs.
 *
 *   gcc -O3 [-march=native] benchmarks/flow_layout.c -o /tmp/flow_layout -lm
 *   /tmp/flow_layout LAYOUT DIST HUGE CELLS_PER_DP [PREFETCH [AHEAD]]
 *
 * LAYOUT 0: (z, y, x), x fastest (the state's, the C loop's); 1: z fastest.
 * DIST 0 none; 1 per parcel (by marker); 2 by position, a second array, at each move;
 *      3 in 8-byte cells (marker, distance) moved with the parcel (LAYOUT 1 only);
 *      4 per parcel, booked after each carry from a trail; 5 by position, from a trail.
 * HUGE 1: madvise(MADV_HUGEPAGE) on the arrays.
 * PREFETCH (DIST 3): 0 none, 1 the centre column AHEAD cells up, 2 the 9 columns,
 *      3 five columns; 10: the 9 columns and a branch-free choice (table per mask).
 * Prints moves, cells drawn, seconds and M moves/s. Written to measure, not to ship.
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <sys/mman.h>
static inline uint64_t next(uint64_t *s){uint64_t x=*s;x^=x>>12;x^=x<<25;x^=x>>27;*s=x;return x*0x2545F4914F6CDD1DULL;}
static double now(){struct timespec t;clock_gettime(CLOCK_MONOTONIC,&t);return t.tv_sec+1e-9*t.tv_nsec;}
typedef struct {int32_t m; float d;} C2;
int main(int argc,char**argv){
  int layout=atoi(argv[1]); int dist=atoi(argv[2]); int pf=argc>5?atoi(argv[5]):0; long PA=argc>6?atol(argv[6]):8; int huge=atoi(argv[3]); int cpd=atoi(argv[4]);
  int nx=145,ny=205,nz=400; int sx=nx+2,sy=ny+2,sz=nz+2; long N=(long)sx*sy*sz;
  long s_x,s_y,s_z;
  if(layout==0){s_x=1;s_y=sx;s_z=(long)sx*sy;} else {s_z=1;s_x=sz;s_y=(long)sz*sx;}
  size_t bytes=N*4; bytes=(bytes+(2<<20))&~((size_t)(2<<20)-1);
  int32_t*g=mmap(0,bytes,PROT_READ|PROT_WRITE,MAP_PRIVATE|MAP_ANONYMOUS,-1,0);
  float*dw=mmap(0,bytes,PROT_READ|PROT_WRITE,MAP_PRIVATE|MAP_ANONYMOUS,-1,0);
  C2*cs=mmap(0,2*bytes,PROT_READ|PROT_WRITE,MAP_PRIVATE|MAP_ANONYMOUS,-1,0);
  if(dist==3){for(long i=0;i<N;i++) cs[i].d=0;}
  if(huge){madvise(g,bytes,MADV_HUGEPAGE);madvise(dw,bytes,MADV_HUGEPAGE);}
  for(int z=0;z<sz;z++)for(int y=0;y<sy;y++)for(int x=0;x<sx;x++){
    long i=x*s_x+y*s_y+z*s_z; int v;
    if(z==sz-1) v=-3; else if(x==0||y==0||z==0||x==sx-1||y==sy-1) v=-4; else v=(int)i;
    g[i]=v; dw[i]=0;}
  int n_dp=107; int gx=(int)ceil(sqrt(n_dp*(double)nx/ny)); int gy=(n_dp+gx-1)/gx;
  long dp[200]; int k=0;
  for(int a=0;a<gx;a++)for(int b=0;b<gy;b++){ if(k>=n_dp) break;
    int x=(int)lround(6+(nx-13)*(gx>1?(double)a/(gx-1):0)); int y=(int)lround(6+(ny-13)*(gy>1?(double)b/(gy-1):0));
    dp[k++]=(x+1)*s_x+(y+1)*s_y+1*s_z;}
  long up[9]; double wd[9]; float len[9];
  for(int dy=-1,r=0;dy<=1;dy++)for(int dx=-1;dx<=1;dx++,r++){up[r]=s_z+dy*s_y+dx*s_x;len[r]=sqrt(1.0+dx*dx+dy*dy);wd[r]=pow(len[r],-4.0);}
  uint64_t s=12345|1; static long tr[100000]; static unsigned char tj[100000]; int nt=0; long long moves=0; long nd=0;
  double t0=now();
  if(dist==3 && pf>=10){ for(long i=0;i<N;i++) cs[i].m=g[i];
  static double cum[512][8];
  for(int mask=0;mask<512;mask++){ double tot=0; for(int r=0;r<9;r++) if(mask>>r&1) tot+=wd[r];
    double acc=0; int last=-1; for(int r=0;r<9;r++) if(mask>>r&1) last=r;
    for(int r=0;r<8;r++){ if(mask>>r&1) acc+=wd[r]; cum[mask][r]= (r>=last)?1.0: acc/tot; } }
  for(int c=0;c<cpd;c++)for(int d=0;d<n_dp;d++){
    long v=dp[d]; if(cs[v].m<0) continue; cs[v].m=-1; nd++;
    for(;;){ int32_t mk[9]; unsigned mask=0;
      for(int r=0;r<9;r++) __builtin_prefetch(&cs[v+up[r]+PA]);
      for(int r=0;r<9;r++){mk[r]=cs[v+up[r]].m; mask|=(unsigned)(mk[r]>=0)<<r;}
      if(!mask){cs[v].m=(mk[4]==-3)?-3:-2;break;}
      double u=(double)(next(&s)>>11)*(1.0/9007199254740992.0);
      const double*cm=cum[mask]; int j=0; for(int r=0;r<8;r++) j+=(u>=cm[r]);
      long src=v+up[j]; cs[v].m=mk[j]; cs[v].d=cs[src].d+len[j]; v=src; cs[v].m=-1; moves++;}
  }
  } else
  if(dist==3){for(long i=0;i<N;i++) cs[i].m=g[i];
  for(int c=0;c<cpd;c++)for(int d=0;d<n_dp;d++){
    long v=dp[d]; if(cs[v].m<0) continue; cs[v].m=-1; nd++;
    for(;;){ double w[9],tot=0; int32_t mk[9];
      if(pf==1) __builtin_prefetch(&cs[v+up[4]+PA]); else if(pf==2){for(int r=0;r<9;r++) __builtin_prefetch(&cs[v+up[r]+PA]);} else if(pf==3){__builtin_prefetch(&cs[v+up[1]+PA]);__builtin_prefetch(&cs[v+up[3]+PA]);__builtin_prefetch(&cs[v+up[4]+PA]);__builtin_prefetch(&cs[v+up[5]+PA]);__builtin_prefetch(&cs[v+up[7]+PA]);}
      for(int r=0;r<9;r++){mk[r]=cs[v+up[r]].m; double x=mk[r]>=0?wd[r]:0.0; w[r]=x; tot+=x;}
      if(tot<=0){cs[v].m=(mk[4]==-3)?-3:-2;break;}
      double u=(double)(next(&s)>>11)*(1.0/9007199254740992.0)*tot;
      int j=0; double acc=w[0]; while(j<8&&(acc<=u||w[j]==0.0)) acc+=w[++j];
      cs[v].m=mk[j]; if(0) dw[mk[j]]+=len[j]; else if(dist==2) dw[v]=dw[v+up[j]]+len[j]; else if(dist==4||dist==5){tr[nt]=v; tj[nt++]=j;} else if(dist==3){cs[v].d=cs[v+up[j]].d+len[j];} v+=up[j]; cs[v].m=-1; moves++;}
    if(dist==4){for(int i=0;i<nt;i++) dw[cs[tr[i]].m]+=len[tj[i]]; nt=0;} if(dist==5){for(int i=0;i<nt;i++) dw[tr[i]]=dw[tr[i]+up[tj[i]]]+len[tj[i]]; nt=0;}
  }
  } else {
  for(int c=0;c<cpd;c++)for(int d=0;d<n_dp;d++){
    long v=dp[d]; if(g[v]<0) continue; g[v]=-1; nd++;
    for(;;){ double w[9],tot=0; int32_t mk[9];
      for(int r=0;r<9;r++){mk[r]=g[v+up[r]]; double x=mk[r]>=0?wd[r]:0.0; w[r]=x; tot+=x;}
      if(tot<=0){g[v]=(mk[4]==-3)?-3:-2;break;}
      double u=(double)(next(&s)>>11)*(1.0/9007199254740992.0)*tot;
      int j=0; double acc=w[0]; while(j<8&&(acc<=u||w[j]==0.0)) acc+=w[++j];
      g[v]=mk[j]; if(dist==1) dw[mk[j]]+=len[j]; else if(dist==2) dw[v]=dw[v+up[j]]+len[j]; else if(dist==4||dist==5){tr[nt]=v; tj[nt++]=j;} else if(dist==3){cs[v].d=cs[v+up[j]].d+len[j];} v+=up[j]; g[v]=-1; moves++;}
    if(dist==4){for(int i=0;i<nt;i++) dw[g[tr[i]]]+=len[tj[i]]; nt=0;} if(dist==5){for(int i=0;i<nt;i++) dw[tr[i]]=dw[tr[i]+up[tj[i]]]+len[tj[i]]; nt=0;}
  }
  }
  double t=now()-t0;
  printf("layout %d dist %d huge %d: %lld moves %ld cells %.2f s %.1f M moves/s\n",layout,dist,huge,moves,nd,t,moves/t/1e6);
}
