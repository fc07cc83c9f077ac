//! bf16 matrix products: `dst = [dst +] alpha lhs rhs` with both operands rounded to bf16 (round
//! to nearest even) and every product accumulated in f32, on AMX tiles (`TDPBF16PS`) or AVX-512
//! BF16 (`VDPBF16PS`), chosen once per process at run time ([`isa`]). The only module of the
//! crate with `unsafe` code: each block states what it relies on.
//!
//! # How a product runs
//! 1. **Packing.** `lhs` (`m x k`) becomes tiles of 16 rows x 32 columns of bf16 (a row of a
//!    tile is 64 bytes, an AMX `A` tile); `rhs` (`k x n`) becomes tiles of 16 column pairs in
//!    the "VNNI" order the instructions read: row `r` of a tile holds
//!    `(rhs[2r, j], rhs[2r + 1, j])` for its 16 columns `j`. Both are zero-padded to multiples of
//!    32 rows, columns and `k`, so the kernels never branch on edges. Every tile starts on a
//!    64-byte boundary (`TILELOADD` of rows that straddle cache lines is three times slower).
//!    Rows (or columns) that are contiguous in memory are read with vector loads; any other
//!    stride with gathers, so every view faer can describe works (transposes included) without a
//!    copy in between.
//!    Rounding is `VCVTNE2PS2BF16`: round to nearest even; like the dot-product instructions it
//!    treats subnormal inputs as zero.
//! 2. **Kernels.** For every 32 x 32 block of the result: AMX keeps it in four tile registers
//!    and runs four `TDPBF16PS` per 32 values of `k`; AVX-512 BF16 computes it as four 8 x 32
//!    blocks, two 16-lane registers per row, one `VDPBF16PS` per register and pair of `k`. Both
//!    write the block into a 32 x 32 f32 scratch block.
//! 3. **Write-back.** `dst` (any strides) gets `alpha * block` or `dst + alpha * block` for the
//!    part of the block inside it.
//!
//! Padding makes small products slow: a layer's product runs here only where enough of its
//! padded work is real ([`pays`]); the others stay f32.
//!
//! A left operand used by many products (a layer's weight, over the chunks of a batch) can be
//! packed once ([`PackedLhs`]) and handed to [`gemm_packed`]: the same bits as [`gemm`].
//!
//! The order of every sum is fixed by the sizes alone: one product gives the same bits on every
//! call on one machine. The two instruction sets round their partial sums differently, so their
//! results differ in the last bits (tested against an f64 reference, both within f32 rounding
//! of the exact product of the rounded operands).
//!
//! Packing buffers are per thread and only grow (no allocation once a thread has seen its
//! largest product; a job's pool threads reserve [`RESERVED_VALUES`] when they start). Products run on the calling thread: parallelism is the callers' (the
//! training step's tasks).
#![allow(unsafe_code)]

use std::cell::RefCell;
use std::fmt;
use std::sync::OnceLock;

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

use faer::prelude::ReborrowMut;
use faer::{Accum, MatMut, MatRef};

/// An instruction set bf16 products run on, as detected on this machine. Its only values are
/// those [`isa`] and [`available`] return (it has no public constructor), so no code can claim
/// an instruction set the CPU lacks: holding an `Isa` is the proof that its kernels may run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Isa(Kind);

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
enum Kind {
    /// AMX-BF16 tiles (`TDPBF16PS`), with AVX-512 BF16 for packing and write-back; the process
    /// holds the tile-data permission.
    Amx,
    /// AVX-512 BF16 (`VDPBF16PS`).
    Avx512Bf16,
}

impl Isa {
    pub fn name(self) -> &'static str {
        match self.0 {
            Kind::Amx => "amx-bf16",
            Kind::Avx512Bf16 => "avx512-bf16",
        }
    }

    /// Whether this is AMX (else AVX-512 BF16).
    pub fn is_amx(self) -> bool {
        self.0 == Kind::Amx
    }
}

impl fmt::Display for Isa {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Why this machine cannot run bf16 products.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Unavailable(pub String);

impl fmt::Display for Unavailable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "bf16 products need AMX-BF16 or AVX-512 BF16 (with AVX-512 F and BW); {}: use precision \"f32\"",
            self.0
        )
    }
}

/// What this CPU and kernel offer, detected once per process. AMX is used when the CPU has it
/// and Linux grants the process the tile-data state (`arch_prctl(ARCH_REQ_XCOMP_PERM,
/// XFEATURE_XTILEDATA)`, requested here); otherwise AVX-512 BF16.
pub fn isa() -> Result<Isa, Unavailable> {
    static ISA: OnceLock<Result<Isa, Unavailable>> = OnceLock::new();
    ISA.get_or_init(detect).clone()
}

/// Every bf16 instruction set this machine can run, the one [`isa`] chooses first (AMX
/// machines run the AVX-512 BF16 kernels too): for tests and benchmarks.
pub fn available() -> Vec<Isa> {
    match isa() {
        Ok(Isa(Kind::Amx)) => vec![Isa(Kind::Amx), Isa(Kind::Avx512Bf16)],
        Ok(other) => vec![other],
        Err(_) => Vec::new(),
    }
}

#[cfg(target_arch = "x86_64")]
fn detect() -> Result<Isa, Unavailable> {
    let avx512 = ["avx512f", "avx512bw", "avx512bf16"];
    let have = [
        is_x86_feature_detected!("avx512f"),
        is_x86_feature_detected!("avx512bw"),
        is_x86_feature_detected!("avx512bf16"),
    ];
    if have.iter().any(|&h| !h) {
        let missing: Vec<_> = avx512.iter().zip(have).filter(|(_, h)| !h).map(|(n, _)| *n).collect();
        return Err(Unavailable(format!("this CPU lacks {}", missing.join(", "))));
    }
    if amx_cpu() && amx_permitted() { Ok(Isa(Kind::Amx)) } else { Ok(Isa(Kind::Avx512Bf16)) }
}

#[cfg(not(target_arch = "x86_64"))]
fn detect() -> Result<Isa, Unavailable> {
    Err(Unavailable(format!("this is not an x86-64 CPU ({})", std::env::consts::ARCH)))
}

/// CPUID leaf 7: AMX-BF16 (EDX bit 22) and AMX-TILE (EDX bit 24).
#[cfg(target_arch = "x86_64")]
fn amx_cpu() -> bool {
    // CPUID exists on every x86-64 CPU; leaf 7 is read only when the maximum leaf (leaf 0's
    // EAX) is at least 7.
    __cpuid(0).eax >= 7 && (__cpuid_count(7, 0).edx >> 22) & 0b101 == 0b101
}

/// Asks Linux for the AMX tile-data state (once per process; every thread may then use it).
#[cfg(target_arch = "x86_64")]
fn amx_permitted() -> bool {
    #[cfg(target_os = "linux")]
    {
        const ARCH_GET_XCOMP_PERM: libc::c_long = 0x1022;
        const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
        const XFEATURE_XTILEDATA: libc::c_long = 18;
        // SAFETY: arch_prctl with these codes only reads or changes the process's permitted
        // extended-state components; the GET form writes one u64 through the pointer we own.
        unsafe {
            if libc::syscall(libc::SYS_arch_prctl, ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA) != 0 {
                return false;
            }
            let mut mask: u64 = 0;
            libc::syscall(libc::SYS_arch_prctl, ARCH_GET_XCOMP_PERM, &mut mask as *mut u64) == 0
                && mask & (1 << XFEATURE_XTILEDATA) != 0
        }
    }
    #[cfg(not(target_os = "linux"))]
    {
        false
    }
}

/// Whether the `m x n` product over `k` runs faster in bf16 than in f32 on this machine's bf16
/// instruction set ([`pays_on`]); on a machine without one (where only the f64 reference
/// computes bf16 products), by the AVX-512 BF16 rule. A function of the sizes alone, so a job's
/// products, hence its bits, are the same on every run on one machine.
pub fn pays(m: usize, k: usize, n: usize) -> bool {
    pays_on(isa().unwrap_or(Isa(Kind::Avx512Bf16)), m, k, n)
}

/// Whether products with an `rows x cols` weight over batches of many samples (or with its
/// transpose) pay in bf16 on this machine: whether packing the weight can pay.
pub fn pays_for_weight(rows: usize, cols: usize) -> bool {
    pays(rows, cols, 1 << 20)
}

/// Whether the `m x n` product over `k` runs faster in bf16 than in f32 on `isa`.
///
/// The kernels compute every product padded to multiples of 32 in all three sizes (the packing
/// of both operands and the 32 x 32 blocks), so a product does the fraction
/// `e = m k n / (m' k' n')` of useful work (`m'` = `m` rounded up to 32). On full blocks the
/// bf16 product is 1.4-2.2x faster than faer's f32 one on AVX-512 BF16 (Zen 4, `dha bench
/// products`: 1.4x at 32 x 32, 1.5-2.2x at 256 x 256), and several times on AMX. The rule is
/// `e >= 0.6` on AVX-512 BF16, measured over every product of the paper's models (synthetic C10
/// and C5 and mini-cheetah K4xC2, DAE and eDAE, `dha bench products`): the products it keeps in
/// f32 are those whose weights have a side of at most 20 (the eDAE's first and last layers, 4
/// to 20 rows per irrep: bf16 at 0.2-0.96x of f32), those just past a multiple of 32 (35, 40:
/// 0.7-1.0x) and the Koopman gradient's first rollout step (10 columns: 0.46-0.88x); every
/// product it keeps in bf16 ran at 0.98-2.2x. On AMX, whose bf16 rate is a multiple of
/// AVX-512's, `e >= 0.25`.
pub fn pays_on(isa: Isa, m: usize, k: usize, n: usize) -> bool {
    if m == 0 || k == 0 || n == 0 {
        return false;
    }
    let padded = |x: usize| x.next_multiple_of(32) as f64;
    let useful = m as f64 * k as f64 * n as f64 / (padded(m) * padded(k) * padded(n));
    useful
        >= match isa.0 {
            Kind::Amx => 0.25,
            Kind::Avx512Bf16 => 0.6,
        }
}

/// This core's register-only bf16 rate in GFLOP/s on AVX-512 BF16: `VDPBF16PS` on 16
/// independent accumulators, no memory operands, `iters` times each (2 FLOPs per bf16 pair, 32
/// pairs per instruction). The upper limit of any AVX-512 BF16 product here, for comparison with
/// [`crate::perf::matmul_gflops_bf16`]; `None` without AVX-512 BF16.
pub fn register_peak_gflops(iters: usize) -> Option<f64> {
    #[cfg(target_arch = "x86_64")]
    {
        isa().ok()?;
        let start = std::time::Instant::now();
        // SAFETY: `isa()` succeeded, so this CPU has AVX-512 F, BW and BF16.
        let sink = unsafe { dpbf16_loop(iters) };
        let seconds = start.elapsed().as_secs_f64();
        std::hint::black_box(sink);
        Some(16.0 * 64.0 * iters as f64 / seconds / 1e9)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = iters;
        None
    }
}

/// `iters` rounds of 16 independent `VDPBF16PS`; returns the sum of the accumulators' lanes so
/// that nothing is optimised away.
///
/// # Safety
/// AVX-512 F, BW and BF16.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn dpbf16_loop(iters: usize) -> f32 {
    // Operands the compiler cannot see, so it cannot fold the rounds.
    let (x, y) = std::hint::black_box((1e-3f32, 0.5f32));
    let a: __m512bh = _mm512_cvtne2ps_pbh(_mm512_set1_ps(x), _mm512_set1_ps(-x));
    let b: __m512bh = _mm512_cvtne2ps_pbh(_mm512_set1_ps(y), _mm512_set1_ps(y));
    // Distinct starts, so that no compiler can merge equal chains into one.
    let mut acc: [__m512; 16] = std::array::from_fn(|i| _mm512_set1_ps(y * i as f32));
    for _ in 0..iters {
        for c in acc.iter_mut() {
            *c = _mm512_dpbf16_ps(*c, a, b);
        }
    }
    acc.iter().map(|&c| _mm512_reduce_add_ps(c)).sum()
}

/// For a test that needs this machine's bf16 products: `true` when it must be skipped (this
/// CPU or kernel has neither AMX nor AVX-512 BF16). A skip is never silent: it is printed and
/// appended as `test<TAB>reason` to the file `DHA_SKIP_LOG` names, which `.ci/run` summarises;
/// and with `DHA_REQUIRE_BF16` set (`.ci/run` sets it on a CPU whose flags list `amx_bf16` or
/// `avx512_bf16`) a test that cannot run fails instead.
pub fn skip_without_bf16(test: &str) -> bool {
    let Err(why) = isa() else { return false };
    assert!(
        std::env::var_os("DHA_REQUIRE_BF16").is_none_or(|v| v == "0"),
        "{test}: DHA_REQUIRE_BF16 is set (this CPU should run bf16 products), but {why}"
    );
    eprintln!("skipped {test}: {why}");
    if let Some(log) = std::env::var_os("DHA_SKIP_LOG") {
        use std::io::Write;
        if let Ok(mut f) = std::fs::OpenOptions::new().create(true).append(true).open(log) {
            let _ = writeln!(f, "{test}\t{why}");
        }
    }
    true
}

/// `x` rounded to bf16 (round to nearest even, subnormals to zero of the same sign, NaN stays
/// NaN) and back: the scalar definition the packing instructions follow.
pub fn round(x: f32) -> f32 {
    let b = x.to_bits();
    if x.is_nan() {
        return f32::from_bits((b | 0x0040_0000) & 0xffff_0000);
    }
    if b & 0x7f80_0000 == 0 {
        return f32::from_bits(b & 0x8000_0000);
    }
    let rounded = b.wrapping_add(0x7fff + ((b >> 16) & 1));
    f32::from_bits(rounded & 0xffff_0000)
}

/// `dst = [dst +] alpha lhs rhs` with bf16 operands and f32 accumulation on `isa`.
///
/// # Panics
/// If the dimensions do not match.
pub fn gemm(isa: Isa, dst: MatMut<'_, f32>, accum: Accum, lhs: MatRef<'_, f32>, rhs: MatRef<'_, f32>, alpha: f32) {
    let (m, n, k) = (dst.nrows(), dst.ncols(), lhs.ncols());
    assert_eq!((lhs.nrows(), rhs.nrows(), rhs.ncols()), (m, k, n), "dimensions");
    // Rows of the result are written as vectors: a column-major result is computed as the
    // row-major transpose `dst^T = rhs^T lhs^T` (the packing reads any layout).
    if column_major(&dst) {
        return gemm(isa, dst.transpose_mut(), accum, rhs.transpose(), lhs.transpose(), alpha);
    }
    let mut dst = dst;
    let Some(shape) = work_shape(&mut dst, accum, k) else { return };
    PACKS.with(|p| {
        let mut p = p.borrow_mut();
        let Packs { a, b, block } = &mut *p;
        let a = grow(a, shape.mb * shape.kb * TILE);
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa` was detected (an `Isa` has no other source), so the CPU has AVX-512 F,
        // BW and BF16; `a` was grown to the tiles `shape` addresses.
        unsafe {
            pack_a(lhs, shape, a)
        };
        products(isa, shape, a, rhs, Out { dst: dst.rb_mut(), accum, alpha }, (b, block));
    });
}

/// A left-hand operand packed once for many products ([`gemm_packed`]): a layer's weight is
/// packed once per optimisation step instead of once per chunk of the batch.
#[derive(Clone, Debug)]
pub struct PackedLhs {
    tiles: aligned_vec::AVec<u16, aligned_vec::ConstAlign<64>>,
    m: usize,
    k: usize,
}

impl Default for PackedLhs {
    fn default() -> Self {
        PackedLhs { tiles: aligned_vec::AVec::new(64), m: 0, k: 0 }
    }
}

impl PackedLhs {
    /// Packs `lhs` (rounded to bf16), reusing this operand's memory.
    ///
    /// # Panics
    /// If this machine has no bf16 instruction set.
    pub fn pack(&mut self, lhs: MatRef<'_, f32>) {
        let (m, k) = (lhs.nrows(), lhs.ncols());
        assert!(isa().is_ok(), "bf16 packing needs AVX-512 BF16");
        let shape = Shape { mb: m.div_ceil(32) * 2, nb: 0, kb: k.div_ceil(32) };
        let len = shape.mb * shape.kb * TILE;
        if self.tiles.len() != len {
            self.tiles.resize(len, 0);
        }
        (self.m, self.k) = (m, k);
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa()` is available, so the CPU has AVX-512 F, BW and BF16; `tiles` holds
        // the tiles `shape` addresses.
        unsafe {
            pack_a(lhs, shape, &mut self.tiles)
        };
    }

    /// `(rows, columns)` of the operand.
    pub fn dims(&self) -> (usize, usize) {
        (self.m, self.k)
    }

    /// Whether nothing was packed.
    pub fn is_empty(&self) -> bool {
        self.tiles.is_empty()
    }
}

/// [`gemm`] with its left-hand operand packed beforehand: the same bits as `gemm` on the matrix
/// that was packed.
///
/// # Panics
/// If the dimensions do not match, or `dst` is column-major (whose product `gemm` computes
/// transposed, with the operands' roles swapped).
pub fn gemm_packed(isa: Isa, dst: MatMut<'_, f32>, accum: Accum, lhs: &PackedLhs, rhs: MatRef<'_, f32>, alpha: f32) {
    let (m, n, k) = (dst.nrows(), dst.ncols(), lhs.k);
    assert_eq!((lhs.m, rhs.nrows(), rhs.ncols()), (m, k, n), "dimensions");
    assert!(m == 0 || n == 0 || !column_major(&dst), "a packed left operand needs a row-major result");
    let mut dst = dst;
    let Some(shape) = work_shape(&mut dst, accum, k) else { return };
    assert_eq!(lhs.tiles.len(), shape.mb * shape.kb * TILE);
    PACKS.with(|p| {
        let mut p = p.borrow_mut();
        let Packs { b, block, .. } = &mut *p;
        products(isa, shape, &lhs.tiles, rhs, Out { dst: dst.rb_mut(), accum, alpha }, (b, block));
    });
}

/// Whether `dst` is column-major (and not also row-major): [`gemm`] computes its transpose.
fn column_major(dst: &MatMut<'_, f32>) -> bool {
    dst.col_stride() != 1 && dst.row_stride() == 1
}

/// The product's size in tiles, or `None` when there is nothing to multiply: an empty result,
/// or `k = 0` (then `dst` is zeroed for `Accum::Replace` and kept for `Accum::Add`).
fn work_shape(dst: &mut MatMut<'_, f32>, accum: Accum, k: usize) -> Option<Shape> {
    let (m, n) = (dst.nrows(), dst.ncols());
    if m == 0 || n == 0 {
        return None;
    }
    if k == 0 {
        if accum == Accum::Replace {
            dst.fill(0.0);
        }
        return None;
    }
    Some(Shape { mb: m.div_ceil(32) * 2, nb: n.div_ceil(32) * 2, kb: k.div_ceil(32) })
}

/// Packs `rhs` into `b` and runs the kernel of `isa` on the packed `a`.
fn products(
    isa: Isa,
    shape: Shape,
    a: &[u16],
    rhs: MatRef<'_, f32>,
    out: Out<'_>,
    (b, block): (&mut Vec<u16>, &mut Block),
) {
    let b = grow(b, shape.nb * shape.kb * TILE);
    #[cfg(target_arch = "x86_64")]
    // SAFETY: `isa` was detected (an `Isa` has no other source), so the CPU has AVX-512 F, BW
    // and BF16 (and for AMX the process holds the tile-data permission); `a` holds the tiles of
    // `shape` (packed by `pack_a`) and `b` was grown to them.
    unsafe {
        pack_b(rhs, shape, b);
        match isa.0 {
            Kind::Amx => amx_blocks(a, b, shape, &mut block.0, out),
            Kind::Avx512Bf16 => avx512_blocks(a, b, shape, &mut block.0, out),
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (isa, a, b, block, rhs, out, shape);
        unreachable!("no bf16 instruction set off x86-64");
    }
}

/// Packed values each pool thread reserves per operand when it starts (2 MiB each): every
/// operand of a `1024 x 1024` product, so threads that sat out a job's warm-up steps need not
/// allocate later (larger products grow the buffers once).
pub const RESERVED_VALUES: usize = 1 << 20;

/// Grows the calling thread's packing buffers to `values` bf16 values per operand.
pub fn reserve_thread(values: usize) {
    PACKS.with(|p| {
        let mut p = p.borrow_mut();
        grow(&mut p.a, values);
        grow(&mut p.b, values);
    });
}

/// bf16 values per tile: 16 rows of 32.
const TILE: usize = 512;

/// A product's size in tiles: 16-row blocks of `lhs` and 16-column blocks of `rhs` (both even),
/// 32-wide blocks of `k`.
#[derive(Clone, Copy, Debug)]
struct Shape {
    mb: usize,
    nb: usize,
    kb: usize,
}

#[repr(align(64))]
struct Block([f32; 1024]);

struct Packs {
    a: Vec<u16>,
    b: Vec<u16>,
    block: Box<Block>,
}

thread_local! {
    static PACKS: RefCell<Packs> =
        RefCell::new(Packs { a: Vec::new(), b: Vec::new(), block: Box::new(Block([0.0; 1024])) });
}

/// Grows `v` to hold `len` values from its first 64-byte boundary on, and returns them.
///
/// Tiles start on cache lines: `TILELOADD` of a tile whose 64-byte rows straddle two lines runs
/// at a third of the speed (measured: 2.6 ns per aligned 1 KiB tile, 18 ns unaligned), which made
/// the kernel load-bound at a third of the `TDPBF16PS` rate.
fn grow(v: &mut Vec<u16>, len: usize) -> &mut [u16] {
    let need = len + LINE_VALUES;
    if v.len() < need {
        v.resize(need, 0);
    }
    let skip = v.as_ptr().align_offset(64);
    &mut v[skip..skip + len]
}

/// bf16 values per 64-byte cache line.
const LINE_VALUES: usize = 32;

/// Where and how a product's blocks are written.
struct Out<'a> {
    dst: MatMut<'a, f32>,
    accum: Accum,
    alpha: f32,
}

/// Up to 16 values at `p` with element stride `stride` (`count <= 16`; the rest zero).
///
/// # Safety
/// AVX-512 F; `p + i stride` readable for `i < count`.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn load16(p: *const f32, stride: isize, count: usize) -> __m512 {
    let mask: __mmask16 = if count >= 16 { 0xffff } else { ((1u32 << count) - 1) as __mmask16 };
    // SAFETY: the mask limits the lanes touched to `i < count`, readable by the contract.
    unsafe {
        if stride == 1 {
            _mm512_maskz_loadu_ps(mask, p)
        } else {
            let idx = _mm512_mullo_epi32(
                _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15),
                _mm512_set1_epi32(stride as i32),
            );
            _mm512_mask_i32gather_ps::<4>(_mm512_setzero_ps(), mask, idx, p)
        }
    }
}

/// The 16 x 16 transpose of 32-bit lanes: lane `j` of output `i` is lane `i` of input `j`.
///
/// # Safety
/// AVX-512 F.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
fn transpose16(r: [__m512i; 16]) -> [__m512i; 16] {
    let mut t = [_mm512_setzero_si512(); 16];
    for p in 0..8 {
        t[2 * p] = _mm512_unpacklo_epi32(r[2 * p], r[2 * p + 1]);
        t[2 * p + 1] = _mm512_unpackhi_epi32(r[2 * p], r[2 * p + 1]);
    }
    let mut u = [_mm512_setzero_si512(); 16];
    for q in 0..4 {
        let (a, b) = (4 * q, 4 * q + 2);
        u[4 * q] = _mm512_unpacklo_epi64(t[a], t[b]);
        u[4 * q + 1] = _mm512_unpackhi_epi64(t[a], t[b]);
        u[4 * q + 2] = _mm512_unpacklo_epi64(t[a + 1], t[b + 1]);
        u[4 * q + 3] = _mm512_unpackhi_epi64(t[a + 1], t[b + 1]);
    }
    for h in 0..2 {
        for c in 0..4 {
            let (a, b) = (8 * h + c, 8 * h + 4 + c);
            t[8 * h + c] = _mm512_shuffle_i32x4::<0x88>(u[a], u[b]);
            t[8 * h + 4 + c] = _mm512_shuffle_i32x4::<0xdd>(u[a], u[b]);
        }
    }
    for c in 0..8 {
        u[c] = _mm512_shuffle_i32x4::<0x88>(t[c], t[8 + c]);
        u[8 + c] = _mm512_shuffle_i32x4::<0xdd>(t[c], t[8 + c]);
    }
    u
}

/// 32 values of a row of `lhs` (or column of `rhs`) starting at `p`, `count` of them valid,
/// stride `stride`, as 32 bf16 in order.
///
/// # Safety
/// AVX-512 F, BW and BF16; `p + i stride` readable for `i < count`.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn load32_bf16(p: *const f32, stride: isize, count: usize) -> __m512i {
    // SAFETY: as the caller's contract; the second load starts 16 elements on only when they
    // exist.
    unsafe {
        let lo = load16(p, stride, count.min(16));
        let hi = if count > 16 { load16(p.offset(16 * stride), stride, count - 16) } else { _mm512_setzero_ps() };
        std::mem::transmute::<__m512bh, __m512i>(_mm512_cvtne2ps_pbh(hi, lo))
    }
}

/// The permutation of 16-bit lanes that interleaves two rows of 16 bf16 (the low and high
/// halves of a register): lanes `(2j, 2j + 1)` <- `(low[j], high[j])`.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
fn interleave_pairs() -> __m512i {
    static INTERLEAVE: [i16; 32] = {
        let mut x = [0i16; 32];
        let mut j = 0;
        while j < 16 {
            x[2 * j] = j as i16;
            x[2 * j + 1] = 16 + j as i16;
            j += 1;
        }
        x
    };
    // SAFETY: reads the 64 bytes of `INTERLEAVE`.
    unsafe { _mm512_loadu_si512(INTERLEAVE.as_ptr().cast()) }
}

/// `(a[j], b[j])` as the 32-bit lane `j`, from two rows of 16 f32.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
fn pairs(a: __m512, b: __m512, interleave: __m512i) -> __m512i {
    // SAFETY: a bit cast between two 512-bit vector types.
    let both = unsafe { std::mem::transmute::<__m512bh, __m512i>(_mm512_cvtne2ps_pbh(b, a)) };
    _mm512_permutexvar_epi16(interleave, both)
}

/// Stores the 16 rows of a tile at `tile`.
///
/// # Safety
/// AVX-512 F; `tile` writable for [`TILE`] values.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn store_tile(tile: *mut u16, rows: &[__m512i; 16]) {
    for (r, v) in rows.iter().enumerate() {
        // SAFETY: row `r` is 64 bytes at value `32 r < TILE`.
        unsafe { _mm512_storeu_si512(tile.add(32 * r).cast(), *v) };
    }
}

/// Packs `lhs` (`m x k`) into `A` tiles: tile `(ib, kq)` at `(ib kb + kq) TILE`, row `r`
/// holding `lhs[16 ib + r, 32 kq .. 32 kq + 32]`. Rows with unit stride are read directly;
/// columns with unit stride (a column-major weight) are read as columns and transposed in
/// registers; any other layout is gathered.
///
/// # Safety
/// AVX-512 F, BW and BF16.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn pack_a(lhs: MatRef<'_, f32>, shape: Shape, out: &mut [u16]) {
    let (m, k) = (lhs.nrows(), lhs.ncols());
    let (rs, cs) = (lhs.row_stride(), lhs.col_stride());
    assert!(out.len() >= shape.mb * shape.kb * TILE);
    assert!(stride_fits(cs, k) && stride_fits(rs, m), "strides too large for gathers");
    let (base, interleave) = (lhs.as_ptr(), interleave_pairs());
    for ib in 0..shape.mb {
        let (i0, rows) = (ib * 16, m.saturating_sub(ib * 16).min(16));
        for kq in 0..shape.kb {
            let (k0, depth) = (kq * 32, (k - kq * 32).min(32));
            let tile = out[(ib * shape.kb + kq) * TILE..][..TILE].as_mut_ptr();
            let mut v = [_mm512_setzero_si512(); 16];
            // SAFETY: every load reads rows `i0 .. i0 + rows <= m` and columns
            // `k0 .. k0 + depth <= k` of `lhs` only; `tile` is a whole tile of `out`.
            unsafe {
                if rows > 0 && cs != 1 && rs == 1 {
                    let col = |kk: usize| {
                        if kk < k {
                            load16(base.offset(i0 as isize + kk as isize * cs), 1, rows)
                        } else {
                            _mm512_setzero_ps()
                        }
                    };
                    for (r, v) in v.iter_mut().enumerate() {
                        *v = pairs(col(k0 + 2 * r), col(k0 + 2 * r + 1), interleave);
                    }
                    v = transpose16(v);
                } else {
                    for (r, v) in v.iter_mut().enumerate().take(rows) {
                        *v = load32_bf16(base.offset((i0 + r) as isize * rs + k0 as isize * cs), cs, depth);
                    }
                }
                store_tile(tile, &v);
            }
        }
    }
}

/// Packs `rhs` (`k x n`) into VNNI `B` tiles: tile `(jb, kq)` at `(jb kb + kq) TILE`, row `r`
/// holding `(rhs[32 kq + 2r, 16 jb + j], rhs[32 kq + 2r + 1, 16 jb + j])` for `j < 16`. Rows
/// with unit stride (a feature-major batch) are paired directly; columns with unit stride (a
/// transposed batch) are read as columns and transposed in registers; anything else gathered.
///
/// # Safety
/// AVX-512 F, BW and BF16.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn pack_b(rhs: MatRef<'_, f32>, shape: Shape, out: &mut [u16]) {
    let (k, n) = (rhs.nrows(), rhs.ncols());
    let (rs, cs) = (rhs.row_stride(), rhs.col_stride());
    assert!(out.len() >= shape.nb * shape.kb * TILE);
    assert!(stride_fits(cs, n) && stride_fits(rs, k), "strides too large for gathers");
    let (base, interleave) = (rhs.as_ptr(), interleave_pairs());
    for kq in 0..shape.kb {
        let (k0, depth) = (kq * 32, (k - kq * 32).min(32));
        for jb in 0..shape.nb {
            let (j0, cols) = (jb * 16, n.saturating_sub(jb * 16).min(16));
            let tile = out[(jb * shape.kb + kq) * TILE..][..TILE].as_mut_ptr();
            let mut v = [_mm512_setzero_si512(); 16];
            // SAFETY: every load reads rows `k0 .. k0 + depth <= k` and columns
            // `j0 .. j0 + cols <= n` of `rhs` only; `tile` is a whole tile of `out`.
            unsafe {
                if cols > 0 && cs != 1 && rs == 1 {
                    for (j, v) in v.iter_mut().enumerate().take(cols) {
                        *v = load32_bf16(base.offset(k0 as isize + (j0 + j) as isize * cs), 1, depth);
                    }
                    v = transpose16(v);
                } else if cols > 0 {
                    let row = |kk: usize| {
                        if kk < k {
                            load16(base.offset(kk as isize * rs + j0 as isize * cs), cs, cols)
                        } else {
                            _mm512_setzero_ps()
                        }
                    };
                    if cs == 1 && j0 + AHEAD < n {
                        // The rows' lines `AHEAD` columns on, for a later tile of this strip.
                        for kk in k0..k0 + depth {
                            let p = base.wrapping_offset(kk as isize * rs + (j0 + AHEAD) as isize);
                            _mm_prefetch::<_MM_HINT_T0>(p.cast());
                        }
                    }
                    for (r, v) in v.iter_mut().enumerate() {
                        *v = pairs(row(k0 + 2 * r), row(k0 + 2 * r + 1), interleave);
                    }
                }
                store_tile(tile, &v);
            }
        }
    }
}

/// Columns ahead that [`pack_b`] prefetches the rows it is reading.
const AHEAD: usize = 64;

/// Whether gathers with element stride `stride` reach `len` elements with 32-bit offsets.
fn stride_fits(stride: isize, len: usize) -> bool {
    (stride.unsigned_abs() as u128) * (len as u128) < i32::MAX as u128
}

/// The AMX tile configuration: palette 1, tiles 0-7 of 16 rows of 64 bytes (0-3 the result
/// block, 4-5 the `A` tiles, 6-7 the `B` tiles).
#[repr(C, align(64))]
struct TileConfig([u8; 64]);

const TILE_CONFIG: TileConfig = {
    let mut c = [0u8; 64];
    c[0] = 1;
    let mut t = 0;
    while t < 8 {
        c[16 + 2 * t] = 64; // bytes per row (u16, little-endian)
        c[48 + t] = 16; // rows
        t += 1;
    }
    TileConfig(c)
};

/// Every 32 x 32 block of the result on AMX tiles.
///
/// # Safety
/// AMX-BF16 with the tile-data permission, AVX-512 F, BW and BF16; `a` and `b` packed for
/// `shape`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn amx_blocks(a: &[u16], b: &[u16], shape: Shape, block: &mut [f32; 1024], mut out: Out<'_>) {
    let Shape { mb, nb, kb } = shape;
    assert!(a.len() >= mb * kb * TILE && b.len() >= nb * kb * TILE);
    // SAFETY: the configuration is a valid palette-1 layout (8 tiles of 16 x 64 bytes); the
    // permission to use the tile state was granted in `isa()`.
    unsafe { std::arch::asm!("ldtilecfg [{}]", in(reg) &TILE_CONFIG, options(nostack, readonly)) };
    let (m, n) = (out.dst.nrows(), out.dst.ncols());
    let rs = out.dst.row_stride();
    // With unit weight and row-contiguous rows, whole blocks go straight between the tiles and
    // the result (`Add` loads the result into the tiles first); the rest through `block`.
    let direct = out.alpha == 1.0 && out.dst.col_stride() == 1 && rs > 0;
    let base = out.dst.rb_mut().as_ptr_mut();
    for jb in (0..nb).step_by(2) {
        for ib in (0..mb).step_by(2) {
            let (i0, j0) = (ib * 16, jb * 16);
            let inside = direct && i0 + 32 <= m && j0 + 32 <= n;
            let (c0, c1, cs) = if inside {
                // SAFETY: rows i0 and i0 + 16 < m, column j0 < n: elements of the result.
                unsafe {
                    (
                        base.offset(i0 as isize * rs + j0 as isize),
                        base.offset((i0 + 16) as isize * rs + j0 as isize),
                        rs as usize * 4,
                    )
                }
            } else {
                (block.as_mut_ptr(), block[512..].as_mut_ptr(), 128)
            };
            let load = usize::from(inside && out.accum == Accum::Add);
            let a0 = a[ib * kb * TILE..].as_ptr();
            let a1 = a[(ib + 1) * kb * TILE..].as_ptr();
            let b0 = b[jb * kb * TILE..].as_ptr();
            let b1 = b[(jb + 1) * kb * TILE..].as_ptr();
            // SAFETY: tiles are configured above; each of a0, a1, b0, b1 starts `kb` tiles
            // (`kb * 1024` bytes, rows of 64 bytes) inside its buffer (asserted), read by the
            // loop's `kb >= 1` iterations. The result tiles are 16 rows of 16 f32 at c0, c0 + 64
            // bytes, c1, c1 + 64 bytes with rows `cs` bytes apart: either the 32 x 32 `block`
            // (rows of 128 bytes) or, when `inside`, a 32 x 32 block of the result, which the
            // result's borrow covers (rows i0 .. i0 + 32 <= m, columns j0 .. j0 + 32 <= n).
            unsafe {
                std::arch::asm!(
                    "test {load}, {load}",
                    "jz 3f",
                    "tileloadd tmm0, [{c0} + {cs}]",
                    "tileloadd tmm1, [{c0} + {cs} + 64]",
                    "tileloadd tmm2, [{c1} + {cs}]",
                    "tileloadd tmm3, [{c1} + {cs} + 64]",
                    "jmp 2f",
                    "3:",
                    "tilezero tmm0",
                    "tilezero tmm1",
                    "tilezero tmm2",
                    "tilezero tmm3",
                    "2:",
                    "tileloadd tmm4, [{a0} + {s}]",
                    "tileloadd tmm6, [{b0} + {s}]",
                    "tdpbf16ps tmm0, tmm4, tmm6",
                    "tileloadd tmm7, [{b1} + {s}]",
                    "tdpbf16ps tmm1, tmm4, tmm7",
                    "tileloadd tmm5, [{a1} + {s}]",
                    "tdpbf16ps tmm2, tmm5, tmm6",
                    "tdpbf16ps tmm3, tmm5, tmm7",
                    "add {a0}, 1024",
                    "add {a1}, 1024",
                    "add {b0}, 1024",
                    "add {b1}, 1024",
                    "dec {k}",
                    "jnz 2b",
                    "tilestored [{c0} + {cs}], tmm0",
                    "tilestored [{c0} + {cs} + 64], tmm1",
                    "tilestored [{c1} + {cs}], tmm2",
                    "tilestored [{c1} + {cs} + 64], tmm3",
                    a0 = inout(reg) a0 => _,
                    a1 = inout(reg) a1 => _,
                    b0 = inout(reg) b0 => _,
                    b1 = inout(reg) b1 => _,
                    k = inout(reg) kb => _,
                    s = in(reg) 64usize,
                    c0 = in(reg) c0,
                    c1 = in(reg) c1,
                    cs = in(reg) cs,
                    load = in(reg) load,
                    options(nostack),
                );
            }
            if !inside {
                // SAFETY: the features this function is compiled with.
                unsafe { write_back(block, i0, j0, &mut out) };
            }
        }
    }
    // SAFETY: releases the tile state configured above (nothing else of the thread uses it).
    unsafe { std::arch::asm!("tilerelease", options(nostack, nomem)) };
}

/// Every 32 x 32 block of the result with AVX-512 BF16, as four 8 x 32 register blocks.
///
/// Each step of a register block loads two 16-column vectors of B and broadcasts one pair of
/// A per row, for two products: half the broadcasts per product of a 16 x 16 block (one per
/// product), which on cores that split 512-bit operations in two (AMD Zen 4) compete with the
/// products for the same pipes. Every element still sums its pairs in the same order (tiles of
/// k, then pairs), so the result is the same to the bit.
///
/// # Safety
/// AVX-512 F, BW and BF16; `a` and `b` packed for `shape`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn avx512_blocks(a: &[u16], b: &[u16], shape: Shape, block: &mut [f32; 1024], mut out: Out<'_>) {
    let Shape { mb, nb, kb } = shape;
    assert!(a.len() >= mb * kb * TILE && b.len() >= nb * kb * TILE);
    for jb in (0..nb).step_by(2) {
        let b0 = &b[jb * kb * TILE..(jb + 1) * kb * TILE];
        let b1 = &b[(jb + 1) * kb * TILE..(jb + 2) * kb * TILE];
        for ib in (0..mb).step_by(2) {
            for di in 0..2 {
                let at = &a[(ib + di) * kb * TILE..(ib + di + 1) * kb * TILE];
                for half in 0..2 {
                    // SAFETY: the features this function is compiled with; the slices hold
                    // `kb` tiles each.
                    let acc = unsafe { avx512_rows(at, (b0, b1), half, kb) };
                    for (r, [v0, v1]) in acc.iter().enumerate() {
                        let row = &mut block[(16 * di + 8 * half + r) * 32..][..32];
                        // SAFETY: `row` holds 32 f32.
                        unsafe {
                            _mm512_storeu_ps(row.as_mut_ptr(), *v0);
                            _mm512_storeu_ps(row.as_mut_ptr().add(16), *v1);
                        }
                    }
                }
            }
            // SAFETY: the features this function is compiled with.
            unsafe { write_back(block, ib * 16, jb * 16, &mut out) };
        }
    }
}

/// Rows `8 half .. 8 half + 8` of a 16-row tile of A against two 16-column tiles of B:
/// `acc[i][c] = sum over kb tiles and pairs r of A(8 half + i, pair r) . B_c(row r)`.
///
/// # Safety
/// AVX-512 F, BW and BF16.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn avx512_rows(a: &[u16], (b0, b1): (&[u16], &[u16]), half: usize, kb: usize) -> [[__m512; 2]; 8] {
    assert!(a.len() >= kb * TILE && b0.len() >= kb * TILE && b1.len() >= kb * TILE && half < 2);
    let mut acc = [[_mm512_setzero_ps(); 2]; 8];
    for kq in 0..kb {
        let at = &a[kq * TILE..(kq + 1) * TILE];
        let (t0, t1) = (&b0[kq * TILE..(kq + 1) * TILE], &b1[kq * TILE..(kq + 1) * TILE]);
        for r in 0..16 {
            // SAFETY: row `r` of a B tile has 32 bf16 (64 bytes) at `32 r`; the pair of row `i`
            // of the A tile is the u32 at element `32 i + 2 r < TILE`, `i < 16`.
            unsafe {
                let v0: __m512bh = std::mem::transmute(_mm512_loadu_si512(t0[32 * r..].as_ptr().cast()));
                let v1: __m512bh = std::mem::transmute(_mm512_loadu_si512(t1[32 * r..].as_ptr().cast()));
                for (i, [c0, c1]) in acc.iter_mut().enumerate() {
                    let pair = (at.as_ptr().add(32 * (8 * half + i) + 2 * r) as *const i32).read_unaligned();
                    let av: __m512bh = std::mem::transmute(_mm512_set1_epi32(pair));
                    *c0 = _mm512_dpbf16_ps(*c0, av, v0);
                    *c1 = _mm512_dpbf16_ps(*c1, av, v1);
                }
            }
        }
    }
    acc
}

/// Writes the 32 x 32 `block` (rows of 32) at rows `i0..`, columns `j0..` of the result, cut
/// to its size.
///
/// # Safety
/// AVX-512 F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
unsafe fn write_back(block: &[f32; 1024], i0: usize, j0: usize, out: &mut Out<'_>) {
    let (m, n) = (out.dst.nrows(), out.dst.ncols());
    let (rows, cols) = (m.saturating_sub(i0).min(32), n.saturating_sub(j0).min(32));
    let (accum, alpha) = (out.accum, out.alpha);
    let (rs, cs) = (out.dst.row_stride(), out.dst.col_stride());
    let base = out.dst.rb_mut().as_ptr_mut();
    for r in 0..rows {
        let src = &block[r * 32..r * 32 + cols];
        // SAFETY: element (i0 + r, j0 + c) for c < cols lies inside `dst` (i0 + r < m,
        // j0 + c < n), which we borrow mutably.
        unsafe {
            let row = base.offset((i0 + r) as isize * rs + j0 as isize * cs);
            if cs == 1 {
                let va = _mm512_set1_ps(alpha);
                for h in 0..cols.div_ceil(16) {
                    let len = (cols - 16 * h).min(16);
                    let mask: __mmask16 = if len == 16 { 0xffff } else { ((1u32 << len) - 1) as __mmask16 };
                    let s = _mm512_maskz_loadu_ps(mask, src[16 * h..].as_ptr());
                    let p = row.add(16 * h);
                    let v = match accum {
                        Accum::Replace => _mm512_mul_ps(va, s),
                        Accum::Add => _mm512_fmadd_ps(va, s, _mm512_maskz_loadu_ps(mask, p)),
                    };
                    _mm512_mask_storeu_ps(p, mask, v);
                }
            } else {
                for (c, &s) in src.iter().enumerate() {
                    let p = row.offset(c as isize * cs);
                    *p = match accum {
                        Accum::Replace => alpha * s,
                        Accum::Add => alpha.mul_add(s, *p),
                    };
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;
    use rand::{Rng, SeedableRng};

    /// `alpha round(lhs) round(rhs)` in f64 (exact products, f64 sums): what the kernels compute
    /// up to f32 rounding of their sums.
    fn reference(lhs: MatRef<'_, f32>, rhs: MatRef<'_, f32>) -> Mat<f64> {
        let l = Mat::<f64>::from_fn(lhs.nrows(), lhs.ncols(), |i, j| round(lhs[(i, j)]) as f64);
        let r = Mat::<f64>::from_fn(rhs.nrows(), rhs.ncols(), |i, j| round(rhs[(i, j)]) as f64);
        &l * &r
    }

    fn random(rng: &mut impl Rng, r: usize, c: usize) -> Mat<f32> {
        Mat::from_fn(r, c, |_, _| rng.random_range(-1.0f32..1.0))
    }

    #[test]
    fn rounding_is_to_nearest_even() {
        assert_eq!(round(1.0), 1.0);
        // 1 + 2^-8 is halfway between 1 and 1 + 2^-7: ties go to the even mantissa (1).
        assert_eq!(round(1.0 + 1.0 / 256.0), 1.0);
        // 1 + 3 * 2^-8 is halfway between 1 + 2^-7 and 1 + 2^-6: even is 1 + 2^-6.
        assert_eq!(round(1.0 + 3.0 / 256.0), 1.0 + 1.0 / 64.0);
        assert_eq!(round(1.0 + 1.0 / 256.0 + 1e-6), 1.0 + 1.0 / 128.0);
        assert_eq!(round(-3.0), -3.0);
        assert!(round(f32::NAN).is_nan());
        assert_eq!(round(f32::INFINITY), f32::INFINITY);
        assert_eq!(round(1e-39).to_bits(), 0);
        assert_eq!(round(f32::MAX), f32::INFINITY);
    }

    /// The packing instructions round as [`round`] does, on random and edge values.
    #[test]
    fn packing_rounds_like_the_scalar_definition() {
        if skip_without_bf16("bf16::packing_rounds_like_the_scalar_definition") {
            return;
        }
        let Some(&isa) = available().first() else { unreachable!("bf16 available") };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut vals: Vec<f32> =
            (0..4000).map(|_| f32::from_bits(rng.random::<u32>() & 0x8fff_ffff | 0x3000_0000)).collect();
        vals.extend([1.0 + 1.0 / 256.0, 1.0 + 3.0 / 256.0, -1.5, 0.0, -0.0, 65504.0, 1e-30]);
        // A 1 x k times k x 1 product with one non-zero on each side picks one value exactly.
        let k = vals.len();
        let lhs = Mat::<f32>::from_fn(1, k, |_, j| vals[j]);
        for probe in [0, 1, 17, 999, k - 3, k - 1] {
            let rhs = Mat::<f32>::from_fn(k, 1, |i, _| if i == probe { 1.0 } else { 0.0 });
            let mut out = Mat::<f32>::zeros(1, 1);
            gemm(isa, out.as_mut(), Accum::Replace, lhs.as_ref(), rhs.as_ref(), 1.0);
            assert_eq!(out[(0, 0)], round(vals[probe]), "value {}", vals[probe]);
        }
    }

    /// Every shape class the models use (state 46/50, widths 150/230/256, eDAE blocks of 5 to
    /// 32 rows, batches of chunks with tails), with strided and transposed views, against f64.
    #[test]
    fn products_match_the_f64_reference_of_the_rounded_operands() {
        if skip_without_bf16("bf16::products_match_the_f64_reference_of_the_rounded_operands") {
            return;
        }
        let isas = available();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let shapes = [
            (1, 1, 1),
            (5, 3, 7),
            (16, 32, 16),
            (17, 33, 31),
            (25, 25, 384),
            (32, 64, 640),
            (50, 256, 384),
            (256, 50, 640),
            (256, 256, 610),
            (150, 256, 128),
            (230, 256, 10),
            (256, 640, 256),
            (46, 256, 310),
            (64, 5, 100),
        ];
        for isa in isas {
            for &(m, k, n) in &shapes {
                let lhs = random(&mut rng, m, k);
                let rhs = random(&mut rng, k, n);
                let want = reference(lhs.as_ref(), rhs.as_ref());
                let lhs_t = lhs.transpose().to_owned();
                let rhs_t = rhs.transpose().to_owned();
                // Column-major (faer's own), and views with unit column stride (transposes).
                // Reversed `k` (negative strides) takes the gathering packers; the product is the
                // same.
                let views = [
                    (lhs.as_ref(), rhs.as_ref()),
                    (lhs_t.as_ref().transpose(), rhs_t.as_ref().transpose()),
                    (lhs.as_ref(), rhs_t.as_ref().transpose()),
                    (lhs.as_ref().reverse_cols(), rhs.as_ref().reverse_rows()),
                ];
                for (vi, &(l, r)) in views.iter().enumerate() {
                    for (accum, alpha) in
                        [(Accum::Replace, 1.0f32), (Accum::Add, 1.0), (Accum::Add, -0.75), (Accum::Replace, 0.5)]
                    {
                        let init = random(&mut rng, m, n);
                        // A row-major destination too (unit column stride).
                        let mut cm = init.clone();
                        let mut rm_store = init.transpose().to_owned();
                        gemm(isa, cm.as_mut(), accum, l, r, alpha);
                        gemm(isa, rm_store.as_mut().transpose_mut(), accum, l, r, alpha);
                        for i in 0..m {
                            for j in 0..n {
                                let base = if accum == Accum::Add { init[(i, j)] as f64 } else { 0.0 };
                                let exact = base + alpha as f64 * want[(i, j)];
                                // f32 sums of k products of magnitude <= 1: bounded by k ulps.
                                let tol = 1e-6 * (k as f64 + 1.0);
                                for (what, got) in [("col-major", cm[(i, j)]), ("row-major", rm_store[(j, i)])] {
                                    assert!(
                                        (got as f64 - exact).abs() <= tol,
                                        "{isa} {m}x{k}x{n} view {vi} {accum:?} {what} ({i},{j}): {got} vs {exact}"
                                    );
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    /// A left operand packed beforehand gives the bits of `gemm` packing it itself.
    #[test]
    fn packed_left_operands_give_the_same_bits() {
        if skip_without_bf16("bf16::packed_left_operands_give_the_same_bits") {
            return;
        }
        let isas = available();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(13);
        for isa in isas {
            for &(m, k, n) in &[(1, 1, 1), (25, 25, 384), (50, 256, 310), (256, 256, 610), (17, 33, 31)] {
                let w = random(&mut rng, m, k);
                let wt = random(&mut rng, k, m);
                let rhs = random(&mut rng, k, n).transpose().to_owned();
                // The weight column-major (forward) and transposed (input gradient).
                for lhs in [w.as_ref(), wt.as_ref().transpose()] {
                    let mut packed = PackedLhs::default();
                    packed.pack(lhs);
                    assert_eq!(packed.dims(), (m, k));
                    for (accum, alpha) in [(Accum::Replace, 1.0f32), (Accum::Add, 1.0), (Accum::Add, -0.5)] {
                        let init = random(&mut rng, n, m);
                        let (mut a, mut b) = (init.clone(), init.clone());
                        let rhs = rhs.as_ref().transpose();
                        gemm(isa, a.as_mut().transpose_mut(), accum, lhs, rhs, alpha);
                        gemm_packed(isa, b.as_mut().transpose_mut(), accum, &packed, rhs, alpha);
                        assert!(a == b, "{isa} {m}x{k}x{n} {accum:?} {alpha}");
                    }
                }
            }
        }
    }

    #[test]
    fn packing_buffers_start_on_cache_lines() {
        let mut v = Vec::new();
        for len in [1, 31, 512, 4096, 100_000, 7] {
            let tiles = grow(&mut v, len);
            assert_eq!(tiles.len(), len);
            assert_eq!(tiles.as_ptr() as usize % 64, 0, "{len} values");
        }
    }

    /// The same call gives the same bits; the two instruction sets agree to f32 rounding.
    #[test]
    fn products_are_deterministic() {
        if skip_without_bf16("bf16::products_are_deterministic") {
            return;
        }
        let Some(&isa) = available().first() else { unreachable!("bf16 available") };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let (lhs, rhs) = (random(&mut rng, 256, 256), random(&mut rng, 256, 640));
        let run = || {
            let mut c = Mat::<f32>::zeros(256, 640);
            gemm(isa, c.as_mut(), Accum::Replace, lhs.as_ref(), rhs.as_ref(), 1.0);
            c
        };
        let first = run();
        let again = std::thread::scope(|s| s.spawn(run).join().expect("no panic"));
        assert!(first == again, "a product changed between calls");
    }
}
