// Read bandwidth of a buffer that stays in L2: sums KB kilobytes with AVX-512 loads, 20 rounds,
// the best. gcc -O2 -mavx512f -o l2_stream l2_stream.c && ./l2_stream 172   (session 16)
#include <immintrin.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
static double now(){struct timespec t;clock_gettime(CLOCK_MONOTONIC,&t);return t.tv_sec+t.tv_nsec*1e-9;}
int main(int argc,char**argv){
  size_t kb=atoi(argv[1]); size_t n=kb*1024/4;
  float*a=aligned_alloc(64,n*4); for(size_t i=0;i<n;i++)a[i]=1e-3f*(i%7);
  int reps=200000*172/kb; __m512 s0=_mm512_setzero_ps(),s1=s0,s2=s0,s3=s0,s4=s0,s5=s0,s6=s0,s7=s0;
  double best=1e9;
  for(int r=0;r<20;r++){ double t=now();
   for(int k=0;k<reps/20;k++) for(size_t i=0;i<n;i+=128){
    s0=_mm512_add_ps(s0,_mm512_load_ps(a+i)); s1=_mm512_add_ps(s1,_mm512_load_ps(a+i+16));
    s2=_mm512_add_ps(s2,_mm512_load_ps(a+i+32)); s3=_mm512_add_ps(s3,_mm512_load_ps(a+i+48));
    s4=_mm512_add_ps(s4,_mm512_load_ps(a+i+64)); s5=_mm512_add_ps(s5,_mm512_load_ps(a+i+80));
    s6=_mm512_add_ps(s6,_mm512_load_ps(a+i+96)); s7=_mm512_add_ps(s7,_mm512_load_ps(a+i+112));}
   t=(now()-t)/(reps/20); if(t<best)best=t;}
  s0=_mm512_add_ps(_mm512_add_ps(_mm512_add_ps(s0,s1),_mm512_add_ps(s2,s3)),_mm512_add_ps(_mm512_add_ps(s4,s5),_mm512_add_ps(s6,s7)));
  printf("%zu KB: %.3f us per pass, %.1f GB/s (%f)\n",kb,best*1e6,kb*1024/best/1e9,_mm512_reduce_add_ps(s0));
}
