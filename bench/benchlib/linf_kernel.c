/*
 * Copyright 2026 rw_allocator maintainers
 *
 * Licensed under the Apache License, Version 2.0 (the "License");
 * you may not use this file except in compliance with the License.
 * You may obtain a copy of the License at
 *
 *     http://www.apache.org/licenses/LICENSE-2.0
 *
 * Unless required by applicable law or agreed to in writing, software
 * distributed under the License is distributed on an "AS IS" BASIS,
 * WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
 * See the License for the specific language governing permissions and
 * limitations under the License.
 *
 * Bench-only prototype: what a compiled batch L-inf kernel would cost per command.
 * Not part of the package (which is numpy only); bench_allocation.py compiles it with the
 * system C compiler into a temporary directory and calls it through ctypes.
 *
 * Row r: f = argmax_f |w_f . y_r| (first of ties), x_r = W*_f y_r, scaled by 1 / |w_f . y_r|
 * when saturate is set and the command is outside the envelope.
 */
#include <math.h>

void linf_batch(const double *y, long rows, const double *w, long nf, const double *w_star,
                long n, double *out, int saturate)
{
  for (long r = 0; r < rows; ++r) {
    const double y0 = y[3 * r], y1 = y[3 * r + 1], y2 = y[3 * r + 2];
    long best = 0;
    double top = -1.0;
    for (long f = 0; f < nf; ++f) {
      const double p = fabs(w[3 * f] * y0 + w[3 * f + 1] * y1 + w[3 * f + 2] * y2);
      best = p > top ? f : best;   /* branch-free: the facet is random from row to row */
      top = p > top ? p : top;
    }
    const double *m = w_star + best * n * 3;
    double *x = out + n * r;
    for (long k = 0; k < n; ++k) {
      x[k] = m[3 * k] * y0 + m[3 * k + 1] * y1 + m[3 * k + 2] * y2;
    }
    if (saturate && top > 1.0) {
      for (long k = 0; k < n; ++k) {
        x[k] /= top;
      }
    }
  }
}
