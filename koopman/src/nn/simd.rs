//! Explicit SIMD kernels for the `f32` training path: the activations (with the bias of a dense
//! layer fused in), their derivatives (with the bias gradient fused in), and the change of basis
//! of copies of the regular representation fused with the activation.
//!
//! Written once against [`pulp::Simd`] and dispatched at run time to AVX-512, AVX2+FMA or
//! scalar code ([`pulp::Arch`]), so the crate stays compiled for baseline x86-64. Everything
//! operates on feature-major batches (row `f` holds the `n` samples of feature `f`), vectorised
//! over samples, so every lane is used whatever the layer sizes. The `f64` path (gradient
//! checks) uses the scalar reference code of the callers instead.
//!
//! - `exp` for the ELU: `x = k ln2 + r` (two-part `ln2`), `exp(r)` by its degree-6 Taylor
//!   polynomial on `|r| <= ln2 / 2`, `2^k` built in the exponent bits; inputs clamped to
//!   `[-87, 0]` (below, `exp(x) - 1` is `-1` in `f32` anyway). Measured maximal relative error
//!   of `exp` on `[-87, 0]`: 2.2e-7 (about 2 ulp); the ELU then subtracts 1 as before. NaN
//!   propagates (clamping by comparison and select, not `max`).
//! - The fused change of basis keeps the `G` coordinates of one regular copy for a vector of
//!   samples in registers: `G^2` FMAs into the group-element basis, the pointwise step, `G^2`
//!   FMAs back, one load and one or two stores per coordinate. Orders up to 16 are compiled for
//!   their exact `G`; larger groups take the scalar path.
//!
//! Every loop runs over whole vectors of samples and leaves a row's partial last vector to code
//! after it: `pulp`'s partial loads and stores are out-of-line calls, and a call inside the loop
//! makes the compiler spill the loop's registers around it. Measured on the mini-cheetah's rows
//! of 610 samples (2 past the last whole vector; order 8, 32 copies): the fused change of basis
//! 1.16x faster forward and 1.10x backward with the partial vector out of the loop (medians of
//! four alternated runs), the same bits.
//!
//! The kernels are compiled with AVX instructions; the compiler clears the upper register
//! halves (`vzeroupper`) when they return, so the baseline code after them runs at full speed
//! (see [`super::mat::clean_vector_state`] for what happens otherwise).

use pulp::{Arch, Simd, WithSimd};

/// A pointwise function the kernels apply to a vector of samples, and its derivative from its
/// output: what an activation is to these kernels (implemented by [`super::Activation`] with the
/// functions below), so that the kernels know nothing of the activations' type.
pub(crate) trait PointwiseFn: Copy {
    /// `f(x)`.
    fn value<S: Simd>(self, s: S, x: S::f32s) -> S::f32s;
    /// `g f'(x)`, from the output `y = f(x)`.
    fn grad<S: Simd>(self, s: S, y: S::f32s, g: S::f32s) -> S::f32s;
}

/// `exp(x)` for `x <= 0` (see the module documentation).
#[inline(always)]
fn exp_neg<S: Simd>(s: S, x: S::f32s) -> S::f32s {
    let lo = s.splat_f32s(-87.0);
    let x = s.select_f32s(s.less_than_f32s(x, lo), lo, x);
    let magic = s.splat_f32s(12_582_912.0); // 1.5 * 2^23: rounds to an integer in the low bits
    let t = s.mul_add_f32s(x, s.splat_f32s(std::f32::consts::LOG2_E), magic);
    let k = s.sub_f32s(t, magic);
    let r = s.mul_add_f32s(k, s.splat_f32s(-0.693_145_75), x);
    let r = s.mul_add_f32s(k, s.splat_f32s(-1.428_606_8e-6), r);
    let mut p = s.splat_f32s(1.0 / 720.0);
    p = s.mul_add_f32s(p, r, s.splat_f32s(1.0 / 120.0));
    p = s.mul_add_f32s(p, r, s.splat_f32s(1.0 / 24.0));
    p = s.mul_add_f32s(p, r, s.splat_f32s(1.0 / 6.0));
    p = s.mul_add_f32s(p, r, s.splat_f32s(0.5));
    p = s.mul_add_f32s(p, r, s.splat_f32s(1.0));
    p = s.mul_add_f32s(p, r, s.splat_f32s(1.0));
    // 2^k: the low bits of t hold k; shifted into the exponent field and biased.
    let bits = s.wrapping_dyn_shl_u32s(s.transmute_u32s_f32s(t), s.splat_u32s(23));
    let scale = s.transmute_f32s_u32s(s.add_u32s(bits, s.splat_u32s(0x3f80_0000)));
    s.mul_f32s(p, scale)
}

/// ELU: `x` for `x > 0`, `exp(x) - 1` otherwise.
#[inline(always)]
pub(crate) fn elu<S: Simd>(s: S, x: S::f32s) -> S::f32s {
    let e = s.sub_f32s(exp_neg(s, x), s.splat_f32s(1.0));
    s.select_f32s(s.greater_than_f32s(x, s.splat_f32s(0.0)), x, e)
}

/// ReLU. NaN stays NaN: it is not <= 0.
#[inline(always)]
pub(crate) fn relu<S: Simd>(s: S, x: S::f32s) -> S::f32s {
    let zero = s.splat_f32s(0.0);
    s.select_f32s(s.less_than_or_equal_f32s(x, zero), zero, x)
}

/// `g` times the ELU's derivative at its output `y`: `g` where `y > 0`, else `g (y + 1)`.
#[inline(always)]
pub(crate) fn elu_grad<S: Simd>(s: S, y: S::f32s, g: S::f32s) -> S::f32s {
    let pos = s.greater_than_f32s(y, s.splat_f32s(0.0));
    s.select_f32s(pos, g, s.mul_f32s(g, s.add_f32s(y, s.splat_f32s(1.0))))
}

/// `g` times the ReLU's derivative at its output `y`: `g` where `y > 0`, else 0.
#[inline(always)]
pub(crate) fn relu_grad<S: Simd>(s: S, y: S::f32s, g: S::f32s) -> S::f32s {
    let zero = s.splat_f32s(0.0);
    s.select_f32s(s.greater_than_f32s(y, zero), g, zero)
}

struct ActRows<'a, A> {
    act: A,
    v: &'a mut [f32],
    n: usize,
    ld: usize,
    bias: Option<&'a [f32]>,
}

impl<A: PointwiseFn> WithSimd for ActRows<'_, A> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: Simd>(self, s: S) {
        let ActRows { act: a, v, n, ld, bias } = self;
        let lanes = S::F32_LANES;
        for (r, row) in v.chunks_exact_mut(ld).enumerate() {
            let row = &mut row[..n];
            let b = s.splat_f32s(bias.map_or(0.0, |b| b[r]));
            // Whole vectors, then the partial one (a call: kept out of the loop).
            let (whole, tail) = row.split_at_mut(n - n % lanes);
            for x in S::as_mut_simd_f32s(whole).0 {
                *x = a.value(s, s.add_f32s(*x, b));
            }
            if !tail.is_empty() {
                let x = s.add_f32s(s.partial_load_f32s(tail), b);
                s.partial_store_f32s(tail, a.value(s, x));
            }
        }
    }
}

/// `v = act(v + bias)` on the first `n` values of the rows of a feature-major `rows x ld`
/// buffer (`bias`: one value per row).
pub(crate) fn act_rows<A: PointwiseFn>(a: A, v: &mut [f32], n: usize, ld: usize, bias: Option<&[f32]>) {
    if n == 0 {
        return;
    }
    Arch::new().dispatch(ActRows { act: a, v, n, ld, bias });
}

struct ActRowsBack<'a, A> {
    act: A,
    y: &'a [f32],
    g: &'a mut [f32],
    n: usize,
    ld: usize,
    db: Option<&'a mut [f32]>,
}

impl<A: PointwiseFn> WithSimd for ActRowsBack<'_, A> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: Simd>(self, s: S) {
        let ActRowsBack { act: a, y, g, n, ld, mut db } = self;
        let lanes = S::F32_LANES;
        for (r, (gr, yr)) in g.chunks_exact_mut(ld).zip(y.chunks_exact(ld)).enumerate() {
            let (gr, yr) = (&mut gr[..n], &yr[..n]);
            let mut acc = s.splat_f32s(0.0);
            // Whole vectors, then the partial one (a call: kept out of the loop).
            let whole = n - n % lanes;
            let (gw, gt) = gr.split_at_mut(whole);
            let (yw, yt) = yr.split_at(whole);
            for (g, y) in S::as_mut_simd_f32s(gw).0.iter_mut().zip(S::as_simd_f32s(yw).0) {
                *g = a.grad(s, *y, *g);
                acc = s.add_f32s(acc, *g);
            }
            if !gt.is_empty() {
                let t = a.grad(s, s.partial_load_f32s(yt), s.partial_load_f32s(gt));
                s.partial_store_f32s(gt, t);
                acc = s.add_f32s(acc, t);
            }
            if let Some(db) = db.as_deref_mut() {
                db[r] += s.reduce_sum_f32s(acc);
            }
        }
    }
}

/// `g *= act'(y)` on the first `n` values of the rows of `rows x ld` buffers, adding the row
/// sums of the result to `db`.
pub(crate) fn act_rows_backward<A: PointwiseFn>(
    a: A,
    y: &[f32],
    g: &mut [f32],
    n: usize,
    ld: usize,
    db: Option<&mut [f32]>,
) {
    if n == 0 {
        return;
    }
    Arch::new().dispatch(ActRowsBack { act: a, y, g, n, ld, db });
}

struct RowSum<'a> {
    row: &'a [f32],
}

impl WithSimd for RowSum<'_> {
    type Output = f32;
    #[inline(always)]
    fn with_simd<S: Simd>(self, s: S) -> f32 {
        let n = self.row.len();
        let whole = n - n % S::F32_LANES;
        let vectors = S::as_simd_f32s(&self.row[..whole]).0;
        // Four sums, so that each addition's latency hides behind the other three.
        let mut acc = [s.splat_f32s(0.0); 4];
        let quads = vectors.chunks_exact(4);
        for (a, &v) in acc.iter_mut().zip(quads.remainder()) {
            *a = s.add_f32s(*a, v);
        }
        for q in quads {
            for (a, &v) in acc.iter_mut().zip(q) {
                *a = s.add_f32s(*a, v);
            }
        }
        if whole < n {
            acc[0] = s.add_f32s(acc[0], s.partial_load_f32s(&self.row[whole..]));
        }
        s.reduce_sum_f32s(s.add_f32s(s.add_f32s(acc[0], acc[1]), s.add_f32s(acc[2], acc[3])))
    }
}

/// The sum of `row`, in vectors of samples (the order of its additions depends on the
/// instruction set's vector width, as every kernel's here).
pub(crate) fn row_sum(row: &[f32]) -> f32 {
    Arch::new().dispatch(RowSum { row })
}

/// What happens between the two changes of basis.
#[derive(Clone, Copy)]
enum Pointwise<A> {
    /// `y = act(a)`, stored in the group-element buffer.
    Forward(A),
    /// `a = act'(y) a`, `y` read from the group-element buffer.
    Backward(A),
}

struct BasisAct<'a, const G: usize, A> {
    /// `Q[g][r]` at `q[r G + g]`.
    q: &'a [f32],
    /// `perm[c G + r]`: the isotypic row of coordinate `r` of copy `c`.
    perm: &'a [usize],
    n: usize,
    ld: usize,
    step: Pointwise<A>,
    src: &'a [f32],
    grp: GrpBuf<'a>,
    dst: &'a mut [f32],
}

enum GrpBuf<'a> {
    Write(&'a mut [f32]),
    Read(&'a [f32]),
}

impl<const G: usize, A: PointwiseFn> WithSimd for BasisAct<'_, G, A> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: Simd>(self, s: S) {
        let BasisAct { q, perm, n, ld, step, src, mut grp, dst } = self;
        let lanes = S::F32_LANES;
        let q = &q[..G * G];
        // Whole vectors of samples in a loop of their own, the partial last one after it: a
        // partial load or store is a call, and a call in the loop spills every register.
        let whole = n - n % lanes;
        for (c, p) in perm.chunks_exact(G).enumerate() {
            let mut rows = [0usize; G];
            for r in 0..G {
                rows[r] = p[r] * ld;
            }
            let at = RegularCopy { rows: &rows, g0: c * G * ld, ld };
            let mut j = 0;
            while j < whole {
                basis_vector::<S, G, true, A>(s, q, at, j, lanes, step, src, &mut grp, dst);
                j += lanes;
            }
            if j < n {
                basis_vector::<S, G, false, A>(s, q, at, j, n - j, step, src, &mut grp, dst);
            }
        }
    }
}

/// Where one regular copy's coordinates live: the starts of its isotypic rows and of its first
/// group-element row, and the distance between rows.
#[derive(Clone, Copy)]
struct RegularCopy<'a, const G: usize> {
    rows: &'a [usize; G],
    g0: usize,
    ld: usize,
}

/// `len` values from `x` (all `S::F32_LANES` when `WHOLE`).
#[inline(always)]
fn load_as<S: Simd, const WHOLE: bool>(s: S, x: &[f32], len: usize) -> S::f32s {
    if WHOLE { S::as_simd_f32s(&x[..S::F32_LANES]).0[0] } else { s.partial_load_f32s(&x[..len]) }
}

#[inline(always)]
fn store_as<S: Simd, const WHOLE: bool>(s: S, x: &mut [f32], len: usize, v: S::f32s) {
    if WHOLE {
        S::as_mut_simd_f32s(&mut x[..S::F32_LANES]).0[0] = v;
    } else {
        s.partial_store_f32s(&mut x[..len], v);
    }
}

/// The samples `j .. j + len` of one copy: into the group-element basis, the pointwise step,
/// back (see [`BasisAct`]).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn basis_vector<S: Simd, const G: usize, const WHOLE: bool, A: PointwiseFn>(
    s: S,
    q: &[f32],
    RegularCopy { rows, g0, ld }: RegularCopy<'_, G>,
    j: usize,
    len: usize,
    step: Pointwise<A>,
    src: &[f32],
    grp: &mut GrpBuf<'_>,
    dst: &mut [f32],
) {
    let zero = s.splat_f32s(0.0);
    let mut v = [zero; G];
    for r in 0..G {
        v[r] = load_as::<S, WHOLE>(s, &src[rows[r] + j..], len);
    }
    // Into the group-element basis: a = Q v.
    let mut a = [zero; G];
    for r in 0..G {
        for g in 0..G {
            a[g] = s.mul_add_f32s(s.splat_f32s(q[r * G + g]), v[r], a[g]);
        }
    }
    match (step, grp) {
        (Pointwise::Forward(f), GrpBuf::Write(y)) => {
            for g in 0..G {
                a[g] = f.value(s, a[g]);
                store_as::<S, WHOLE>(s, &mut y[g0 + g * ld + j..], len, a[g]);
            }
        }
        (Pointwise::Backward(f), GrpBuf::Read(y)) => {
            for g in 0..G {
                a[g] = f.grad(s, load_as::<S, WHOLE>(s, &y[g0 + g * ld + j..], len), a[g]);
            }
        }
        _ => unreachable!("forward writes the group-element values, backward reads them"),
    }
    // Back to the isotypic basis: o = Q^T a.
    let mut o = [zero; G];
    for g in 0..G {
        for r in 0..G {
            o[r] = s.mul_add_f32s(s.splat_f32s(q[r * G + g]), a[g], o[r]);
        }
    }
    for r in 0..G {
        store_as::<S, WHOLE>(s, &mut dst[rows[r] + j..], len, o[r]);
    }
}

fn basis_act<const G: usize, A: PointwiseFn>(
    basis: BasisRef<'_>,
    (n, ld): (usize, usize),
    step: Pointwise<A>,
    src: &[f32],
    grp: GrpBuf<'_>,
    dst: &mut [f32],
) {
    Arch::new().dispatch(BasisAct::<G, A> { q: basis.q, perm: basis.perm, n, ld, step, src, grp, dst });
}

/// Largest group order with a compiled kernel.
pub(crate) const MAX_ORDER: usize = 16;

macro_rules! by_order {
    ($g:expr, $($args:expr),*) => {
        match $g {
            1 => basis_act::<1, _>($($args),*),
            2 => basis_act::<2, _>($($args),*),
            3 => basis_act::<3, _>($($args),*),
            4 => basis_act::<4, _>($($args),*),
            5 => basis_act::<5, _>($($args),*),
            6 => basis_act::<6, _>($($args),*),
            7 => basis_act::<7, _>($($args),*),
            8 => basis_act::<8, _>($($args),*),
            9 => basis_act::<9, _>($($args),*),
            10 => basis_act::<10, _>($($args),*),
            11 => basis_act::<11, _>($($args),*),
            12 => basis_act::<12, _>($($args),*),
            13 => basis_act::<13, _>($($args),*),
            14 => basis_act::<14, _>($($args),*),
            15 => basis_act::<15, _>($($args),*),
            16 => basis_act::<16, _>($($args),*),
            _ => unreachable!("no kernel for order {}", $g),
        }
    };
}

/// The change between the isotypic basis and the group-element basis of copies of the regular
/// representation, as the kernels read it: the group's order (`<= MAX_ORDER`), `q` (order x
/// order, row-major) and `perm`, where each isotypic row of a copy lives.
#[derive(Clone, Copy, Debug)]
pub(crate) struct BasisRef<'a> {
    pub order: usize,
    pub q: &'a [f32],
    pub perm: &'a [usize],
}

/// Forward of "to the group-element basis, activation, back to the isotypic basis" for `n`
/// samples, rows `ld` values apart: `x` isotypic (input), `y` the activation's output in the
/// group-element basis (copy-major, kept for the backward pass), `out` isotypic.
pub(crate) fn basis_act_forward<A: PointwiseFn>(
    basis: BasisRef<'_>,
    (n, ld): (usize, usize),
    a: A,
    x: &[f32],
    y: &mut [f32],
    out: &mut [f32],
) {
    if n > 0 {
        by_order!(basis.order, basis, (n, ld), Pointwise::Forward(a), x, GrpBuf::Write(y), out);
    }
}

/// Backward of [`basis_act_forward`]: `dout` the gradient at its isotypic output, `y` the
/// stored group-element activations, `din` receives the gradient at its isotypic input.
pub(crate) fn basis_act_backward<A: PointwiseFn>(
    basis: BasisRef<'_>,
    (n, ld): (usize, usize),
    a: A,
    y: &[f32],
    dout: &[f32],
    din: &mut [f32],
) {
    if n > 0 {
        by_order!(basis.order, basis, (n, ld), Pointwise::Backward(a), dout, GrpBuf::Read(y), din);
    }
}

/// The instruction set the `f32` kernels run on here, as [`pulp::Arch`] detects it: `avx512`,
/// `avx2` (with FMA) or `scalar`. Results record it (their provenance): the kernels of
/// different instruction sets may round differently in the last bits.
pub fn isa_name() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if pulp::x86::V4::try_new().is_some() {
            return "avx512";
        }
        if pulp::x86::V3::try_new().is_some() {
            return "avx2";
        }
    }
    "scalar"
}

/// This core's register-only f32 rate in GFLOP/s on the instruction set of [`isa_name`]: fused
/// multiply-adds on independent vector accumulators ([`fitted_chains`] of them), no memory
/// operands, `iters` times each. The upper limit of any f32 product here, for comparison with
/// faer's measured product rate.
pub fn register_peak_gflops(iters: usize) -> f64 {
    register_peak_gflops_on(isa_name(), None, iters).expect("this CPU runs its own instruction set")
}

/// Independent accumulators the register-only loop keeps on `isa`: as many as its vector
/// register file holds beside the two operands and two spares, at most 16 (enough to cover the
/// FMA latency times the FMA pipes of every x86 core so far: 4 cycles x 2 pipes needs 8, Zen 3's
/// 5 x 2 needs 10). AVX-512 has 32 zmm registers: 16 chains. AVX2 (and scalar SSE) has 16 ymm
/// (xmm) registers: 12 chains; 16 chains there need 18 registers, so the loop spills to the
/// stack and reads about 55% of the real peak (measured on Zen 3: 56.6-57.6 GFLOP/s against
/// 102.4-102.7 of a C loop of 12 chains; on Zen 5's AVX2 path the same; see koopman/BENCHMARKS.md).
pub fn fitted_chains(isa: &str) -> usize {
    let registers = match isa {
        "avx512" => 32,
        // x86's AVX2 and SSE; aarch64's NEON has 32 but its loop here is the scalar one.
        _ => 16,
    };
    (registers - 4).min(16)
}

/// The chain counts [`register_peak_gflops_on`] runs (those its loop is compiled for).
pub const PEAK_CHAINS: [usize; 8] = [4, 8, 10, 12, 14, 16, 20, 24];

/// The register-only f32 rate on the instruction set `isa` (`avx512`, `avx2` or `scalar`) with
/// `chains` accumulators (default [`fitted_chains`]; one of [`PEAK_CHAINS`]), or
/// `None` when this CPU cannot run `isa` or `chains` is not one of those. For checking the fit:
/// `dha bench peaks` prints the rate at every chain count beside the fitted one.
pub fn register_peak_gflops_on(isa: &str, chains: Option<usize>, iters: usize) -> Option<f64> {
    let chains = chains.unwrap_or_else(|| fitted_chains(isa));
    let start = std::time::Instant::now();
    let sink = match isa {
        #[cfg(target_arch = "x86_64")]
        "avx512" => fma_loop(pulp::x86::V4::try_new()?, chains, iters)?,
        #[cfg(target_arch = "x86_64")]
        "avx2" => fma_loop(pulp::x86::V3::try_new()?, chains, iters)?,
        "scalar" => fma_loop(pulp::Scalar::new(), chains, iters)?,
        _ => return None,
    };
    let seconds = start.elapsed().as_secs_f64();
    std::hint::black_box(sink);
    Some(2.0 * (chains * sink.1) as f64 * iters as f64 / seconds / 1e9)
}

/// [`FmaLoop`] of `chains` accumulators on `s` (`None`: not a supported count). The list is
/// [`PEAK_CHAINS`]'s (a macro needs literals; the tests check that they agree).
fn fma_loop<S: Simd>(s: S, chains: usize, iters: usize) -> Option<(f32, usize)> {
    macro_rules! chains {
        ($($n:literal)*) => {
            match chains {
                $($n => Some(s.vectorize(FmaLoop::<$n> { iters })),)*
                _ => None,
            }
        };
    }
    chains!(4 8 10 12 14 16 20 24)
}

/// `iters` rounds of `N` independent FMAs; returns the sum of the accumulators' lanes (so that
/// nothing is optimised away) and the lanes of a vector.
struct FmaLoop<const N: usize> {
    iters: usize,
}

impl<const N: usize> WithSimd for FmaLoop<N> {
    type Output = (f32, usize);
    #[inline(always)]
    fn with_simd<S: Simd>(self, s: S) -> (f32, usize) {
        // Operands the compiler cannot see, so it cannot fold the rounds.
        let (x, y) = std::hint::black_box((0.999_f32, 1e-3_f32));
        let (a, b) = (s.splat_f32s(x), s.splat_f32s(y));
        // Distinct starts: chains that start equal compute equal values, which a compiler may
        // merge into one chain (gcc does, in the C loop of koopman/bench/peak.c).
        let mut acc: [S::f32s; N] = std::array::from_fn(|i| s.splat_f32s(y * i as f32));
        for _ in 0..self.iters {
            for c in acc.iter_mut() {
                *c = s.mul_add_f32s(a, *c, b);
            }
        }
        let total = acc.iter().fold(s.splat_f32s(0.0), |t, &c| s.add_f32s(t, c));
        (s.reduce_sum_f32s(total), S::F32_LANES)
    }
}

#[cfg(test)]
mod peak_tests {
    use super::*;

    #[test]
    fn the_peak_loop_keeps_as_many_chains_as_the_register_file_holds() {
        // 32 zmm registers: 16 chains; 16 ymm (or xmm) registers: 12 chains beside the operands.
        assert_eq!(fitted_chains("avx512"), 16);
        assert_eq!(fitted_chains("avx2"), 12);
        assert_eq!(fitted_chains("scalar"), 12);
        // Counts the loop is not compiled for, and instruction sets that do not exist, are refused.
        assert_eq!(register_peak_gflops_on("avx2", Some(13), 1), None);
        assert_eq!(register_peak_gflops_on("sse9", None, 1), None);
        for chains in PEAK_CHAINS {
            assert!(register_peak_gflops_on("scalar", Some(chains), 1).is_some(), "{chains} chains are not compiled");
        }
        assert!(PEAK_CHAINS.contains(&fitted_chains("avx512")) && PEAK_CHAINS.contains(&fitted_chains("avx2")));
        let here = register_peak_gflops_on(isa_name(), None, 1 << 10).expect("this CPU runs its own instruction set");
        assert!(here.is_finite() && here > 0.0, "{here}");
    }
}
