// Fused CPU kernels for the population trainer (autorl_gym/fused.py).
//
// One stack holds M members' copies of one hidden layer, padded to W units:
// arrays are (M, B, W) row-major, member m has counts[m] real units and the
// hidden activation acts[m] (0 relu, 1 elu, 2 tanh, as networks.ACTIVATION_IDS).
// Each row (one member, one sample) is handled by one pass that stays in L1:
// LayerNorm statistics over the real units, gain and shift, activation; padded
// units are written as exact zeros. The backward recomputes the normalised
// value from the pre-activation h and the saved per-row mean and 1/std, and
// takes the activation's derivative from its output y.
//
// Plain IEEE float arithmetic (no -ffast-math); `omp simd` only lets the
// compiler vectorise the loops and their sums. Members (and Adam's elements) are
// split over OpenMP threads, as many as torch uses (torch.set_num_threads). exp is a vectorisable
// polynomial (relative error < 2e-7 over the range that matters).

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

// Work (elements) below which a kernel runs on one thread: starting threads costs more.
#define PARALLEL_MIN (1 << 16)

#define RELU 0
#define ELU 1
#define TANH 2

static inline float exp_poly(float x) {
    // exp(x) = 2^n * exp(r), n = round(x / ln 2), |r| <= ln2 / 2, degree-6 Taylor polynomial.
    x = x < -87.0f ? -87.0f : (x > 88.0f ? 88.0f : x);
    float n = floorf(x * 1.44269504088896341f + 0.5f);
    float r = x - n * 0.693359375f;   // ln 2, high part (exact in float)
    r = r + n * 2.12194440e-4f;       // ln 2 = 0.693359375 - 2.12194440e-4
    float p = 1.0f / 720.0f;
    p = p * r + 1.0f / 120.0f;
    p = p * r + 1.0f / 24.0f;
    p = p * r + 1.0f / 6.0f;
    p = p * r + 0.5f;
    p = p * r + 1.0f;
    p = p * r + 1.0f;
    const int32_t bits = ((int32_t)n + 127) << 23;
    float scale;
    memcpy(&scale, &bits, sizeof scale);
    return p * scale;
}

template <int ACT>
static inline float activate(float u) {
    if (ACT == RELU) return u < 0.0f ? 0.0f : u;  // NaN passes through, as torch.relu
    if (ACT == ELU) return u > 0.0f ? u : exp_poly(u) - 1.0f;
    const float e = exp_poly(-2.0f * fabsf(u));  // tanh(|u|) = (1 - e) / (1 + e)
    const float t = (1.0f - e) / (1.0f + e);
    return u < 0.0f ? -t : t;
}

template <int ACT>
static inline float derivative(float y) {  // d act / d u, from the output y = act(u)
    if (ACT == RELU) return y > 0.0f ? 1.0f : 0.0f;
    if (ACT == ELU) return y > 0.0f ? 1.0f : y + 1.0f;
    return 1.0f - y * y;
}

// One row: x = h + bias over the n real units, y = act(LayerNorm(x) * gain + shift) (or act(x)).
template <int ACT>
static inline void row_forward(const float* h, const float* bias, const float* g, const float* s, int64_t n,
                               int64_t W, int layer_norm, float eps, float* y, float* mean_out, float* rstd_out) {
    if (layer_norm) {
        float sum = 0.0f;
#pragma omp simd reduction(+ : sum)
        for (int64_t j = 0; j < n; ++j) sum += h[j] + bias[j];
        const float mu = sum / (float)n;
        float sq = 0.0f;
#pragma omp simd reduction(+ : sq)
        for (int64_t j = 0; j < n; ++j) {
            const float c = h[j] + bias[j] - mu;
            sq += c * c;
        }
        const float r = 1.0f / sqrtf(sq / (float)n + eps);
        if (mean_out) {
            *mean_out = mu;
            *rstd_out = r;
        }
#pragma omp simd
        for (int64_t j = 0; j < n; ++j) y[j] = activate<ACT>((h[j] + bias[j] - mu) * r * g[j] + s[j]);
    } else {
#pragma omp simd
        for (int64_t j = 0; j < n; ++j) y[j] = activate<ACT>(h[j] + bias[j]);
    }
    if (n < W) memset(y + n, 0, sizeof(float) * (W - n));
}

// One row's backward: dh from dy; the gain, shift and bias gradients dg, ds, db are
// accumulated when not NULL (dg and ds come together).
template <int ACT>
static inline void row_backward(const float* dy, const float* y, const float* h, const float* bias, float mu, float r,
                                const float* g, int64_t n, int64_t W, int layer_norm, float* dh, float* dg, float* ds,
                                float* db) {
    if (layer_norm) {
        float sum_dz = 0.0f, sum_dz_z = 0.0f;
        if (dg) {
#pragma omp simd reduction(+ : sum_dz, sum_dz_z)
            for (int64_t j = 0; j < n; ++j) {
                const float du = dy[j] * derivative<ACT>(y[j]);
                const float z = (h[j] + bias[j] - mu) * r;
                const float dz = du * g[j];
                dg[j] += du * z;
                ds[j] += du;
                dh[j] = dz;
                sum_dz += dz;
                sum_dz_z += dz * z;
            }
        } else {
#pragma omp simd reduction(+ : sum_dz, sum_dz_z)
            for (int64_t j = 0; j < n; ++j) {
                const float du = dy[j] * derivative<ACT>(y[j]);
                const float z = (h[j] + bias[j] - mu) * r;
                const float dz = du * g[j];
                dh[j] = dz;
                sum_dz += dz;
                sum_dz_z += dz * z;
            }
        }
        const float mean_dz = sum_dz / (float)n, mean_dz_z = sum_dz_z / (float)n;
#pragma omp simd
        for (int64_t j = 0; j < n; ++j) dh[j] = r * (dh[j] - mean_dz - (h[j] + bias[j] - mu) * r * mean_dz_z);
    } else {
#pragma omp simd
        for (int64_t j = 0; j < n; ++j) dh[j] = dy[j] * derivative<ACT>(y[j]);
    }
    if (db) {
#pragma omp simd
        for (int64_t j = 0; j < n; ++j) db[j] += dh[j];
    }
    if (n < W) memset(dh + n, 0, sizeof(float) * (W - n));
}

extern "C" {

// Per row: y = act(LayerNorm(h + bias) * gain + shift) (or act(h + bias) without LayerNorm).
// h, y: (M, B, W); bias, gain, shift: (M, W); mean / rstd (M, B) are written when not NULL.
// With a head (head_w (M, K, W) not NULL), the next linear layer is applied in the same pass:
// head_out (M, B, K) = y @ head_w^T + head_b; meant for the small output layer (K = 1 or the action size).
void ln_act_forward(const float* h, const float* bias, const float* gain, const float* shift,
                    const int32_t* counts, const int32_t* acts, int64_t M, int64_t B, int64_t W, int layer_norm,
                    float eps, float* y, float* mean_out, float* rstd_out, const float* head_w, const float* head_b,
                    int64_t K, float* head_out) {
#pragma omp parallel for schedule(static) if (M * B * W >= PARALLEL_MIN)
    for (int64_t m = 0; m < M; ++m) {
        const int64_t n = counts[m];
        const float *bm = bias + m * W, *g = gain + m * W, *s = shift + m * W;
        for (int64_t b = 0; b < B; ++b) {
            const int64_t row = m * B + b;
            float* mo = mean_out ? mean_out + row : 0;
            float* ro = rstd_out ? rstd_out + row : 0;
            const float* x = h + row * W;
            float* out = y + row * W;
            switch (acts[m]) {
                case RELU: row_forward<RELU>(x, bm, g, s, n, W, layer_norm, eps, out, mo, ro); break;
                case ELU: row_forward<ELU>(x, bm, g, s, n, W, layer_norm, eps, out, mo, ro); break;
                default: row_forward<TANH>(x, bm, g, s, n, W, layer_norm, eps, out, mo, ro); break;
            }
            if (!head_w) continue;
            for (int64_t k = 0; k < K; ++k) {
                const float* w = head_w + (m * K + k) * W;
                float acc = 0.0f;
#pragma omp simd reduction(+ : acc)
                for (int64_t j = 0; j < n; ++j) acc += out[j] * w[j];
                head_out[row * K + k] = acc + head_b[m * K + k];
            }
        }
    }
}

// dh (M, B, W) from dy, the gradient at y; with LayerNorm also the gain and shift gradients
// summed over each member's rows (dgain / dshift (M, W), skipped when NULL), and the bias
// gradient dbias (M, W) = dh summed over each member's rows (skipped when NULL).
// With a head (d_head (M, B, K) not NULL, the gradient at head_out): dy is computed in the pass
// as d_head @ head_w (dy is not read), and the head's gradients g_head_w (M, K, W) and
// g_head_b (M, K) are written when not NULL.
void ln_act_backward(const float* dy, const float* y, const float* h, const float* bias, const float* mean,
                     const float* rstd, const float* gain, const int32_t* counts, const int32_t* acts, int64_t M,
                     int64_t B, int64_t W, int layer_norm, float* dh, float* dgain, float* dshift, float* dbias,
                     const float* d_head, const float* head_w, int64_t K, float* g_head_w, float* g_head_b) {
#pragma omp parallel if (M * B * W >= PARALLEL_MIN)
    {
    float* scratch = d_head ? (float*)malloc(sizeof(float) * (W > 0 ? W : 1)) : 0;
#pragma omp for schedule(static)
    for (int64_t m = 0; m < M; ++m) {
        const int64_t n = counts[m];
        const float *bm = bias + m * W, *g = gain + m * W;
        float* dg = dgain ? dgain + m * W : 0;
        float* ds = dshift ? dshift + m * W : 0;
        float* db = dbias ? dbias + m * W : 0;
        if (dg) {
            memset(dg, 0, sizeof(float) * W);
            memset(ds, 0, sizeof(float) * W);
        }
        if (db) memset(db, 0, sizeof(float) * W);
        float* ghw = g_head_w ? g_head_w + m * K * W : 0;
        float* ghb = g_head_w ? g_head_b + m * K : 0;
        if (ghw) {
            memset(ghw, 0, sizeof(float) * K * W);
            memset(ghb, 0, sizeof(float) * K);
        }
        for (int64_t b = 0; b < B; ++b) {
            const int64_t row = m * B + b;
            const float mu = layer_norm ? mean[row] : 0.0f, r = layer_norm ? rstd[row] : 0.0f;
            const float *d = dy ? dy + row * W : 0, *out = y + row * W, *x = h + row * W;
            float* dx = dh + row * W;
            if (d_head) {
                const float* dk = d_head + row * K;
                const float* w = head_w + m * K * W;
#pragma omp simd
                for (int64_t j = 0; j < n; ++j) scratch[j] = dk[0] * w[j];
                for (int64_t k = 1; k < K; ++k) {
#pragma omp simd
                    for (int64_t j = 0; j < n; ++j) scratch[j] += dk[k] * w[k * W + j];
                }
                if (ghw) {
                    for (int64_t k = 0; k < K; ++k) {
#pragma omp simd
                        for (int64_t j = 0; j < n; ++j) ghw[k * W + j] += dk[k] * out[j];
                        ghb[k] += dk[k];
                    }
                }
                d = scratch;
            }
            switch (acts[m]) {
                case RELU: row_backward<RELU>(d, out, x, bm, mu, r, g, n, W, layer_norm, dx, dg, ds, db); break;
                case ELU: row_backward<ELU>(d, out, x, bm, mu, r, g, n, W, layer_norm, dx, dg, ds, db); break;
                default: row_backward<TANH>(d, out, x, bm, mu, r, g, n, W, layer_norm, dx, dg, ds, db); break;
            }
        }
    }
    free(scratch);
    }
}

// One Adam step (as torch.optim.Adam, default settings) over a flat buffer with a
// learning rate per element: m = lerp(m, g, 1 - beta1); v = beta2 v + (1 - beta2) g^2;
// p -= lr / bc1 * m / (sqrt(v) / bc2_sqrt + eps). 1 - beta1 and 1 - beta2 come from the
// caller (computed in double, as torch does: 1 - 0.999f is not 0.001f).
void adam_step(float* p, const float* grad, float* m, float* v, const float* lr, int64_t n, float beta2,
               float one_minus_beta1, float one_minus_beta2, float bc1, float bc2_sqrt, float eps) {
#pragma omp parallel for simd schedule(static) if (n >= PARALLEL_MIN)
    for (int64_t i = 0; i < n; ++i) {
        const float g = grad[i];
        const float mi = m[i] + one_minus_beta1 * (g - m[i]);
        const float vi = v[i] * beta2 + one_minus_beta2 * g * g;
        m[i] = mi;
        v[i] = vi;
        p[i] -= (lr[i] / bc1) * mi / (sqrtf(vi) / bc2_sqrt + eps);
    }
}

}  // extern "C"
