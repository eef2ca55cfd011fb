/* One layer of a gain policy's forward pass: y[j] = sum_i x[i] * w[i * n_out + j].
 *
 * Each output is accumulated from i = 0 upwards, a multiply then an add (never fused), from
 * +0.0: the same bits whether the SSE2 path (two outputs a register, eight outputs a block)
 * or the plain C path runs, on any CPU. Part of sitl_bridge/core/_kernels.pyx (PolicyCore).
 */
#ifndef SITL_BRIDGE_POLICY_KERNEL_H
#define SITL_BRIDGE_POLICY_KERNEL_H

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

static void policy_layer(const double *x, const double *w, double *y, int n_in, int n_out)
{
    int i, j = 0;
#if defined(__SSE2__)
    for (; j + 8 <= n_out; j += 8) {
        __m128d a0 = _mm_setzero_pd(), a1 = _mm_setzero_pd(), a2 = _mm_setzero_pd(), a3 = _mm_setzero_pd();
        const double *wj = w + j;
        for (i = 0; i < n_in; i++, wj += n_out) {
            __m128d xi = _mm_set1_pd(x[i]);
            a0 = _mm_add_pd(a0, _mm_mul_pd(xi, _mm_loadu_pd(wj)));
            a1 = _mm_add_pd(a1, _mm_mul_pd(xi, _mm_loadu_pd(wj + 2)));
            a2 = _mm_add_pd(a2, _mm_mul_pd(xi, _mm_loadu_pd(wj + 4)));
            a3 = _mm_add_pd(a3, _mm_mul_pd(xi, _mm_loadu_pd(wj + 6)));
        }
        _mm_storeu_pd(y + j, a0);
        _mm_storeu_pd(y + j + 2, a1);
        _mm_storeu_pd(y + j + 4, a2);
        _mm_storeu_pd(y + j + 6, a3);
    }
#endif
    for (; j < n_out; j++) {
        double acc = 0.0;
        const double *wj = w + j;
        for (i = 0; i < n_in; i++, wj += n_out)
            acc += x[i] * wj[0];
        y[j] = acc;
    }
}

#endif
