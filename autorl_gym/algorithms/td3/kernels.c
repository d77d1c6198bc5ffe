// Fused CPU kernels for the population trainer (autorl_gym/trainers/fused.py; called through the
// checks of autorl_gym/trainers/kernels.py).
//
// One stack holds M members' copies of one hidden layer, padded to W units:
// arrays are (M, B, W) row-major, member m has counts[m] real units and the
// hidden activation acts[m] (ids of networks.ACTIVATION_IDS, passed in as -DAUTORL_ACT_* macros).
// Each row (one member, one sample) is handled in L1: LayerNorm statistics over
// the real units, gain and shift, activation; padded units are written as exact
// zeros. The backward recomputes the normalised value from the pre-activation h
// and the saved per-row mean and 1/std, and takes the activation's derivative
// from its output y.
//
// Plain IEEE float arithmetic (no -ffast-math): `omp simd` and GCC/clang vector
// extensions (vectors of the target's register width) vectorise the loops; row sums are summed as a tree
// in a fixed order. Members (and Adam's elements) are
// split over OpenMP threads, as many as torch uses (torch.set_num_threads). exp is
// a vectorisable polynomial: elu and tanh come out within 1.4e-7 of float64
// (tests/test_fused.py).

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include <type_traits>

// Work (elements) below which a kernel runs on one thread: starting threads costs more.
#define PARALLEL_MIN (1 << 16)

// The activation table is Python's (autorl_gym.networks.ACTIVATION_IDS), given by the build as macros.
#if !defined(AUTORL_ACT_RELU) || !defined(AUTORL_ACT_ELU) || !defined(AUTORL_ACT_TANH) || !defined(AUTORL_N_ACTIVATIONS)
#error "build through autorl_gym/trainers/kernels.py: it passes the activation ids as -DAUTORL_ACT_* macros"
#endif
#define RELU AUTORL_ACT_RELU
#define ELU AUTORL_ACT_ELU
#define TANH AUTORL_ACT_TANH

// Error codes of the kernels (autorl_gym/trainers/kernels.py turns them into a ValueError).
#define OK 0
#define BAD_ACTIVATION 1
#define BAD_COUNT 2

// Every member's activation id and unit count checked before any work: a bad one would pick
// no loop (or read past a row), so the kernel returns its error code instead.
static int check_members(const int32_t* counts, const int32_t* acts, int64_t M, int64_t W) {
    for (int64_t m = 0; m < M; ++m) {
        if (acts[m] != RELU && acts[m] != ELU && acts[m] != TANH) return BAD_ACTIVATION;
        if (counts[m] < 0 || counts[m] > W) return BAD_COUNT;
    }
    return OK;
}

// Calls f(std::integral_constant<int, A>{}) for the activation id act, so that one call site
// reaches the loop compiled for each activation.
template <class F>
static inline void with_activation(int act, F f) {
    switch (act) {
        case RELU: f(std::integral_constant<int, RELU>{}); break;
        case ELU: f(std::integral_constant<int, ELU>{}); break;
        case TANH: f(std::integral_constant<int, TANH>{}); break;
    }  // any other id was refused by check_members
}

// Calls f(std::integral_constant<int, K>{}) for K = 1..8 (the output layer's size as a template
// argument, so its K accumulators live in registers); returns false for other K.
template <class F>
static inline bool with_small_k(int64_t K, F f) {
    switch (K) {
        case 1: f(std::integral_constant<int, 1>{}); return true;
        case 2: f(std::integral_constant<int, 2>{}); return true;
        case 3: f(std::integral_constant<int, 3>{}); return true;
        case 4: f(std::integral_constant<int, 4>{}); return true;
        case 5: f(std::integral_constant<int, 5>{}); return true;
        case 6: f(std::integral_constant<int, 6>{}); return true;
        case 7: f(std::integral_constant<int, 7>{}); return true;
        case 8: f(std::integral_constant<int, 8>{}); return true;
    }
    return false;
}

// Vectors of the target's widest registers (GCC/clang vector extensions): 16 floats with AVX-512,
// 8 with AVX, 4 otherwise. A vector wider than the registers is not split cleanly: with AVX2 a
// 16-float accumulator lived on the stack and its lane sum went through integer registers, which
// made the LayerNorm kernels several times slower (docs/speed.md, "Training backends").
#if defined(__AVX512F__)
#define LANES 16
#elif defined(__AVX__)
#define LANES 8
#else
#define LANES 4
#endif
typedef float vf __attribute__((vector_size(4 * LANES)));
typedef float v4 __attribute__((vector_size(16)));
#if LANES >= 8
typedef float v8 __attribute__((vector_size(32)));
#endif
#if LANES == 16
typedef float v16 __attribute__((vector_size(64)));
#endif

static inline vf loadv(const float* p) {
    vf v;
    memcpy(&v, p, sizeof v);
    return v;
}

static inline void storev(float* p, vf v) { memcpy(p, &v, sizeof v); }

// The sum of the lanes as a tree (halves added, then quarters...); memcpy splits a vector into
// its halves, which compilers turn into register moves (no __builtin_shufflevector: gcc >= 12 only).
static inline float hsum4(v4 c) { return (c[0] + c[2]) + (c[1] + c[3]); }
#if LANES >= 8
static inline float hsum8(v8 a) {
    v4 lo, hi;
    memcpy(&lo, &a, sizeof lo);
    memcpy(&hi, (const char*)&a + sizeof lo, sizeof hi);
    return hsum4(lo + hi);
}
#endif
#if LANES == 16
static inline float hsum16(v16 v) {
    v8 lo, hi;
    memcpy(&lo, &v, sizeof lo);
    memcpy(&hi, (const char*)&v + sizeof lo, sizeof hi);
    return hsum8(lo + hi);
}
#endif

static inline float hsumv(vf v) {
#if LANES == 16
    return hsum16(v);
#elif LANES == 8
    return hsum8(v);
#else
    return hsum4(v);
#endif
}

// Row sums are kept in vector registers and summed by a tree at the end: an `omp simd
// reduction` leaves the final lane sum to the compiler, which without -ffast-math adds the
// lanes one after another (LANES dependent adds per row, the kernels' largest cost per row).

// sum_{j<n} (a[j] + b[j])
static inline float sum_plus(const float* a, const float* b, int64_t n) {
    vf acc = {};
    int64_t j = 0;
    for (; j + LANES <= n; j += LANES) acc += loadv(a + j) + loadv(b + j);
    float sum = hsumv(acc);
    for (; j < n; ++j) sum += a[j] + b[j];
    return sum;
}

// sum_{j<n} (a[j] + b[j] - m)^2
static inline float sum_sq_centered(const float* a, const float* b, float m, int64_t n) {
    vf acc = {};
    int64_t j = 0;
    for (; j + LANES <= n; j += LANES) {
        const vf c = loadv(a + j) + loadv(b + j) - m;
        acc += c * c;
    }
    float sum = hsumv(acc);
    for (; j < n; ++j) {
        const float c = a[j] + b[j] - m;
        sum += c * c;
    }
    return sum;
}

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

template <int ACT>
static inline vf derivative_v(vf y) {  // derivative<ACT> on every lane
    const vf one = (vf){} + 1.0f, zero = {};
    if (ACT == RELU) return y > zero ? one : zero;
    if (ACT == ELU) return y > zero ? one : y + one;
    return one - y * y;
}

// Pass 1 of a LayerNorm row's backward: dz = dy * act'(y) * gain (into dx), the sums of dz
// and dz * z (z the normalised input), and with GRADS the gain and shift gradients.
template <int ACT, bool GRADS>
static inline void row_backward_sums(const float* d, const float* out, const float* x, const float* bias,
                                     const float* g, float m, float r, int64_t n, float* dx, float* dg, float* ds,
                                     float* sum_dz, float* sum_dz_z) {
    vf s1 = {}, s2 = {};
    int64_t j = 0;
    for (; j + LANES <= n; j += LANES) {
        const vf du = loadv(d + j) * derivative_v<ACT>(loadv(out + j));
        const vf z = (loadv(x + j) + loadv(bias + j) - m) * r;
        const vf dz = du * loadv(g + j);
        if (GRADS) {
            storev(dg + j, loadv(dg + j) + du * z);
            storev(ds + j, loadv(ds + j) + du);
        }
        storev(dx + j, dz);
        s1 += dz;
        s2 += dz * z;
    }
    float a = hsumv(s1), c = hsumv(s2);
    for (; j < n; ++j) {
        const float du = d[j] * derivative<ACT>(out[j]);
        const float z = (x[j] + bias[j] - m) * r;
        const float dz = du * g[j];
        if (GRADS) {
            dg[j] += du * z;
            ds[j] += du;
        }
        dx[j] = dz;
        a += dz;
        c += dz * z;
    }
    *sum_dz = a;
    *sum_dz_z = c;
}

// Rows are processed in tiles of TILE rows of one member: each pass runs over the tile's
// rows before the next pass starts, so the rows' reductions are independent work the CPU
// overlaps (one row at a time, every step waits on the previous reduction), and a tile
// (TILE x W floats) stays in L1.
#define TILE 8

// The output pass of a tile: y = act((h + bias - mu) * r * gain + shift) (or act(h + bias)),
// padded units 0. Also recomputes y in the backward when the forward did not keep it.
template <int ACT>
static inline void tile_output(const float* h, const float* bias, const float* g, const float* s, const float* mu,
                               const float* r, int64_t rows, int64_t n, int64_t W, int layer_norm, float* y) {
    for (int64_t t = 0; t < rows; ++t) {
        const float* x = h + t * W;
        float* out = y + t * W;
        if (layer_norm) {
            const float m = mu[t], rt = r[t];
#pragma omp simd
            for (int64_t j = 0; j < n; ++j) out[j] = activate<ACT>((x[j] + bias[j] - m) * rt * g[j] + s[j]);
        } else {
#pragma omp simd
            for (int64_t j = 0; j < n; ++j) out[j] = activate<ACT>(x[j] + bias[j]);
        }
        if (n < W) memset(out + n, 0, sizeof(float) * (W - n));
    }
}

// One tile of rows: x = h + bias over the n real units, y = act(LayerNorm(x) * gain + shift) (or act(x)).
template <int ACT>
static inline void tile_forward(const float* h, const float* bias, const float* g, const float* s, int64_t rows,
                                int64_t n, int64_t W, int layer_norm, float eps, float* y, float* mean_out,
                                float* rstd_out) {
    if (layer_norm) {
        float mu[TILE], r[TILE];
        for (int64_t t = 0; t < rows; ++t) {
            const float* x = h + t * W;
            mu[t] = sum_plus(x, bias, n) / (float)n;
        }
        for (int64_t t = 0; t < rows; ++t) {
            const float* x = h + t * W;
            const float m = mu[t];
            const float sq = sum_sq_centered(x, bias, m, n);
            r[t] = 1.0f / sqrtf(sq / (float)n + eps);
        }
        if (mean_out) {
            for (int64_t t = 0; t < rows; ++t) {
                mean_out[t] = mu[t];
                rstd_out[t] = r[t];
            }
        }
        tile_output<ACT>(h, bias, g, s, mu, r, rows, n, W, layer_norm, y);
    } else {
        tile_output<ACT>(h, bias, g, s, 0, 0, rows, n, W, layer_norm, y);
    }
}

// One tile's backward: dh from dy; the gain, shift and bias gradients dg, ds, db are
// accumulated when not NULL (dg and ds come together). mean, rstd: the tile's saved statistics.
template <int ACT>
static inline void tile_backward(const float* dy, const float* y, const float* h, const float* bias, const float* mean,
                                 const float* rstd, const float* g, int64_t rows, int64_t n, int64_t W, int layer_norm,
                                 float* dh, float* dg, float* ds, float* db) {
    if (layer_norm) {
        float mean_dz[TILE], mean_dz_z[TILE];
        for (int64_t t = 0; t < rows; ++t) {
            const float *d = dy + t * W, *out = y + t * W, *x = h + t * W, m = mean[t], r = rstd[t];
            float* dx = dh + t * W;
            float sum_dz, sum_dz_z;
            if (dg)
                row_backward_sums<ACT, true>(d, out, x, bias, g, m, r, n, dx, dg, ds, &sum_dz, &sum_dz_z);
            else
                row_backward_sums<ACT, false>(d, out, x, bias, g, m, r, n, dx, dg, ds, &sum_dz, &sum_dz_z);
            mean_dz[t] = sum_dz / (float)n;
            mean_dz_z[t] = sum_dz_z / (float)n;
        }
        for (int64_t t = 0; t < rows; ++t) {
            const float *x = h + t * W, m = mean[t], r = rstd[t], a = mean_dz[t], c = mean_dz_z[t];
            float* dx = dh + t * W;
#pragma omp simd
            for (int64_t j = 0; j < n; ++j) dx[j] = r * (dx[j] - a - (x[j] + bias[j] - m) * r * c);
        }
    } else {
        for (int64_t t = 0; t < rows; ++t) {
            const float *d = dy + t * W, *out = y + t * W;
            float* dx = dh + t * W;
#pragma omp simd
            for (int64_t j = 0; j < n; ++j) dx[j] = d[j] * derivative<ACT>(out[j]);
        }
    }
    for (int64_t t = 0; t < rows; ++t) {
        float* dx = dh + t * W;
        if (db) {
#pragma omp simd
            for (int64_t j = 0; j < n; ++j) db[j] += dx[j];
        }
        if (n < W) memset(dx + n, 0, sizeof(float) * (W - n));
    }
}

// The output layer on one row: out[k] = b[k] + sum_j<n y[j] w[k][j] (w rows W apart), all K
// sums in one pass over y with K vector accumulators (K a template argument, up to 8).
template <int K>
static inline void head_dots(const float* y, const float* w, const float* b, int64_t n, int64_t W, float* out) {
    vf acc[K];
    for (int k = 0; k < K; ++k) acc[k] = (vf){};
    int64_t j = 0;
    for (; j + LANES <= n; j += LANES) {
        const vf yv = loadv(y + j);
        for (int k = 0; k < K; ++k) acc[k] += yv * loadv(w + k * W + j);
    }
    for (int k = 0; k < K; ++k) {
        float sum = hsumv(acc[k]);
        for (int64_t i = j; i < n; ++i) sum += y[i] * w[k * W + i];
        out[k] = sum + b[k];
    }
}

static inline void head_forward(const float* y, const float* w, const float* b, int64_t n, int64_t W, int64_t K,
                                float* out) {
    if (with_small_k(K, [&](auto k) { head_dots<decltype(k)::value>(y, w, b, n, W, out); })) return;
    for (int64_t k = 0; k < K; ++k) {
        float acc = 0.0f;
#pragma omp simd reduction(+ : acc)
        for (int64_t j = 0; j < n; ++j) acc += y[j] * w[k * W + j];
        out[k] = acc + b[k];
    }
}

// The gradient at the last hidden layer's output from the output layer's: dy[j] = sum_k d[k] w[k][j].
template <int K>
static inline void head_grad(const float* d, const float* w, int64_t n, int64_t W, float* dy) {
    int64_t j = 0;
    for (; j + LANES <= n; j += LANES) {
        vf acc = d[0] * loadv(w + j);
        for (int k = 1; k < K; ++k) acc += d[k] * loadv(w + k * W + j);
        memcpy(dy + j, &acc, sizeof acc);
    }
    for (; j < n; ++j) {
        float acc = 0.0f;
        for (int k = 0; k < K; ++k) acc += d[k] * w[k * W + j];
        dy[j] = acc;
    }
}

static inline void head_backward(const float* d, const float* w, int64_t n, int64_t W, int64_t K, float* dy) {
    if (with_small_k(K, [&](auto k) { head_grad<decltype(k)::value>(d, w, n, W, dy); })) return;
#pragma omp simd
    for (int64_t j = 0; j < n; ++j) dy[j] = d[0] * w[j];
    for (int64_t k = 1; k < K; ++k) {
#pragma omp simd
        for (int64_t j = 0; j < n; ++j) dy[j] += d[k] * w[k * W + j];
    }
}

// The output layer's weight gradient over one tile: g[k][j] += sum_t d[t][k] y[t][j] for j < n
// (d: rows x K, y rows W apart), each g element read and written once per tile.
template <int K>
static inline void head_weight_grad_tile(const float* d, const float* y, int64_t rows, int64_t n, int64_t W, float* g) {
    int64_t j = 0;
    for (; j + LANES <= n; j += LANES) {
        vf yv[TILE];
        for (int64_t t = 0; t < rows; ++t) yv[t] = loadv(y + t * W + j);
        for (int k = 0; k < K; ++k) {
            vf acc = loadv(g + k * W + j);
            for (int64_t t = 0; t < rows; ++t) acc += d[t * K + k] * yv[t];
            memcpy(g + k * W + j, &acc, sizeof acc);
        }
    }
    for (; j < n; ++j)
        for (int k = 0; k < K; ++k)
            for (int64_t t = 0; t < rows; ++t) g[k * W + j] += d[t * K + k] * y[t * W + j];
}

static inline void head_weight_grad(const float* d, const float* y, int64_t rows, int64_t n, int64_t W, int64_t K,
                                    float* g) {
    if (with_small_k(K, [&](auto k) { head_weight_grad_tile<decltype(k)::value>(d, y, rows, n, W, g); })) return;
    for (int64_t t = 0; t < rows; ++t)
        for (int64_t k = 0; k < K; ++k) {
#pragma omp simd
            for (int64_t j = 0; j < n; ++j) g[k * W + j] += d[t * K + k] * y[t * W + j];
        }
}

extern "C" {

// Per row: y = act(LayerNorm(h + bias) * gain + shift) (or act(h + bias) without LayerNorm).
// h, y: (M, B, W); bias, gain, shift: (M, W); mean / rstd (M, B) are written when not NULL.
// With a head (head_w (M, K, W) not NULL), the next linear layer is applied in the same pass:
// head_out (M, B, K) = y @ head_w^T + head_b; meant for the small output layer (K = 1 or the action size).
// y may then be NULL: it is not written (the backward recomputes it), which saves a pass over memory.
int ln_act_forward(const float* h, const float* bias, const float* gain, const float* shift,
                   const int32_t* counts, const int32_t* acts, int64_t M, int64_t B, int64_t W, int layer_norm,
                   float eps, float* y, float* mean_out, float* rstd_out, const float* head_w, const float* head_b,
                   int64_t K, float* head_out) {
    const int status = check_members(counts, acts, M, W);
    if (status != OK) return status;
#pragma omp parallel if (M * B * W >= PARALLEL_MIN)
    {
    float* tile = y ? 0 : (float*)malloc(sizeof(float) * TILE * (W > 0 ? W : 1));
#pragma omp for schedule(static)
    for (int64_t m = 0; m < M; ++m) {
        const int64_t n = counts[m];
        const float *bm = bias + m * W, *g = gain + m * W, *s = shift + m * W;
        for (int64_t b = 0; b < B; b += TILE) {
            const int64_t row = m * B + b, rows = B - b < TILE ? B - b : TILE;
            float* mo = mean_out ? mean_out + row : 0;
            float* ro = rstd_out ? rstd_out + row : 0;
            const float* x = h + row * W;
            float* out = y ? y + row * W : tile;
            with_activation(acts[m], [&](auto a) {
                tile_forward<decltype(a)::value>(x, bm, g, s, rows, n, W, layer_norm, eps, out, mo, ro);
            });
            if (!head_w) continue;
            for (int64_t t = 0; t < rows; ++t)
                head_forward(out + t * W, head_w + m * K * W, head_b + m * K, n, W, K, head_out + (row + t) * K);
        }
    }
    free(tile);
    }
    return OK;
}

// dh (M, B, W) from dy, the gradient at y; with LayerNorm also the gain and shift gradients
// summed over each member's rows (dgain / dshift (M, W), skipped when NULL), and the bias
// gradient dbias (M, W) = dh summed over each member's rows (skipped when NULL).
// With a head (d_head (M, B, K) not NULL, the gradient at head_out): dy is computed in the pass
// as d_head @ head_w (dy is not read), and the head's gradients g_head_w (M, K, W) and
// g_head_b (M, K) are written when not NULL. y NULL: recomputed from h, the statistics, gain and shift.
int ln_act_backward(const float* dy, const float* y, const float* h, const float* bias, const float* mean,
                    const float* rstd, const float* gain, const float* shift, const int32_t* counts, const int32_t* acts, int64_t M,
                    int64_t B, int64_t W, int layer_norm, float* dh, float* dgain, float* dshift, float* dbias,
                    const float* d_head, const float* head_w, int64_t K, float* g_head_w, float* g_head_b) {
    const int status = check_members(counts, acts, M, W);
    if (status != OK) return status;
#pragma omp parallel if (M * B * W >= PARALLEL_MIN)
    {
    float* scratch = d_head ? (float*)malloc(sizeof(float) * TILE * (W > 0 ? W : 1)) : 0;
    float* tile = y ? 0 : (float*)malloc(sizeof(float) * TILE * (W > 0 ? W : 1));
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
        for (int64_t b = 0; b < B; b += TILE) {
            const int64_t row = m * B + b, rows = B - b < TILE ? B - b : TILE;
            const float* mu = layer_norm ? mean + row : 0;
            const float* r = layer_norm ? rstd + row : 0;
            const float *d = dy ? dy + row * W : 0, *x = h + row * W;
            const float* out = y ? y + row * W : tile;
            float* dx = dh + row * W;
            if (!y) {
                const float* s = shift + m * W;
                with_activation(acts[m], [&](auto a) {
                    tile_output<decltype(a)::value>(x, bm, g, s, mu, r, rows, n, W, layer_norm, tile);
                });
            }
            if (d_head) {
                const float* w = head_w + m * K * W;
                for (int64_t t = 0; t < rows; ++t) {
                    const float* dk = d_head + (row + t) * K;
                    head_backward(dk, w, n, W, K, scratch + t * W);
                    if (ghw)
                        for (int64_t k = 0; k < K; ++k) ghb[k] += dk[k];
                }
                if (ghw) head_weight_grad(d_head + row * K, out, rows, n, W, K, ghw);
                d = scratch;
            }
            with_activation(acts[m], [&](auto a) {
                tile_backward<decltype(a)::value>(d, out, x, bm, mu, r, g, rows, n, W, layer_norm, dx, dg, ds, db);
            });
        }
    }
    free(scratch);
    free(tile);
    }
    return OK;
}

// One Adam step (as torch.optim.Adam, default settings) over a flat buffer with a
// learning rate per element: m = lerp(m, g, 1 - beta1); v = beta2 v + (1 - beta2) g^2;
// p -= lr / bc1 * m / (sqrt(v) / bc2_sqrt + eps). 1 - beta1 and 1 - beta2 come from the
// caller (computed in double, as torch does: 1 - 0.999f is not 0.001f).
// clip > 0: each gradient element is first clamped to [-clip, clip] (NaN stays NaN, as torch.clamp).
// bc1 and bc2_sqrt, which change with every step, come last.
int adam_step(float* p, const float* grad, float* m, float* v, const float* lr, int64_t n, float beta2,
              float one_minus_beta1, float one_minus_beta2, float eps, float clip, float bc1, float bc2_sqrt) {
    const int clamp = clip > 0;
#pragma omp parallel for simd schedule(static) if (n >= PARALLEL_MIN)
    for (int64_t i = 0; i < n; ++i) {
        float g = grad[i];
        if (clamp) g = g > clip ? clip : (g < -clip ? -clip : g);
        const float mi = m[i] + one_minus_beta1 * (g - m[i]);
        const float vi = v[i] * beta2 + one_minus_beta2 * g * g;
        m[i] = mi;
        v[i] = vi;
        p[i] -= (lr[i] / bc1) * mi / (sqrtf(vi) / bc2_sqrt + eps);
    }
    return OK;
}

}  // extern "C"
