//! Gradient checks of every layer against central finite differences (f64).

use std::sync::Arc;

use faer::{Accum, Par};

use super::mat::{feature_major, feature_major_mut};
use super::*;
use crate::testutil::{check_grad, randn, rng};

/// A made-up irrep table exercising every code path: trivial, a second 1-dim real irrep and a
/// 2-dim complex-type irrep with endomorphisms `I` and `J`.
pub(crate) fn toy_table() -> Arc<IrrepTable> {
    Arc::new(IrrepTable {
        irreps: vec![
            IrrepInfo { id: "t".into(), dim: 1, endomorphisms: vec![vec![(0, 0, 1.0)]] },
            IrrepInfo { id: "s".into(), dim: 1, endomorphisms: vec![vec![(0, 0, 1.0)]] },
            IrrepInfo {
                id: "c".into(),
                dim: 2,
                endomorphisms: vec![vec![(0, 0, 1.0), (1, 1, 1.0)], vec![(0, 1, -1.0), (1, 0, 1.0)]],
            },
        ],
    })
}

/// A random orthogonal `n x n` matrix (column-major), by Gram-Schmidt.
pub(crate) fn random_orthogonal(n: usize, seed: u64) -> Vec<f64> {
    let mut r = rng(seed);
    let mut q = randn(&mut r, n * n);
    for j in 0..n {
        for k in 0..j {
            let dot: f64 = (0..n).map(|i| q[j * n + i] * q[k * n + i]).sum();
            for i in 0..n {
                q[j * n + i] -= dot * q[k * n + i];
            }
        }
        let norm: f64 = (0..n).map(|i| q[j * n + i].powi(2)).sum::<f64>().sqrt();
        for i in 0..n {
            q[j * n + i] /= norm;
        }
    }
    q
}

fn expanded(lin: &IsoLinear, p: &[f64]) -> Vec<f64> {
    let mut dense = vec![0.0; lin.dense_range().end];
    lin.expand(p, &mut dense);
    dense
}

fn check_linear(input: &IsoLayout, output: &IsoLayout, bias: bool, seed: u64) {
    let n = 7;
    let lin = IsoLinear::new(input, output, bias, &mut Offsets { params: 3, dense: 5, packs: 2 });
    let np = 3 + lin.param_range().len();
    let (di, dout) = (input.dim(), output.dim());
    let mut r = rng(seed);
    let params = randn(&mut r, np);
    let x = randn(&mut r, di * n);
    let weights = randn(&mut r, dout * n);
    let objective = |p: &[f64], x: &[f64]| {
        let mut y = vec![0.0; dout * n];
        let dense = expanded(&lin, p);
        lin.forward(Weights::new(p, &dense), feature_major(x, di, n), feature_major_mut(&mut y, dout, n), Par::Seq);
        y.iter().zip(&weights).map(|(a, b)| a * b).sum::<f64>()
    };
    let dense = expanded(&lin, &params);
    let w = Weights::new(&params, &dense);
    let mut scratch = vec![0.0; lin.scratch_len()];
    let mut grads = vec![0.0; np];
    let mut dx = vec![f64::NAN; di * n];
    let (xm, dy) = (feature_major(&x, di, n), feature_major(&weights, dout, n));
    lin.bias_backward(&mut grads, dy);
    let pass = Backprop { x: xm, dy, dx: Some((feature_major_mut(&mut dx, di, n), Accum::Replace)) };
    lin.backward(w, &mut grads, pass, &mut scratch, Par::Seq);
    check_grad("linear params", &params, &grads, |p| objective(p, &x), 1e-7);
    check_grad("linear input", &x, &dx, |xx| objective(&params, xx), 1e-7);
    assert!(grads[..3].iter().all(|&g| g == 0.0), "gradient outside the layer's parameters");
    // Accumulating mode adds to what is there.
    let base = randn(&mut r, di * n);
    let mut acc = base.clone();
    let mut g2 = vec![0.0; np];
    let pass = Backprop { x: xm, dy, dx: Some((feature_major_mut(&mut acc, di, n), Accum::Add)) };
    lin.backward(w, &mut g2, pass, &mut scratch, Par::Seq);
    for ((a, b), d) in acc.iter().zip(&base).zip(&dx) {
        assert!((a - b - d).abs() < 1e-12);
    }
}

#[test]
fn dense_layer_gradients() {
    check_linear(&IsoLayout::plain(5), &IsoLayout::plain(4), true, 1);
    check_linear(&IsoLayout::plain(3), &IsoLayout::plain(6), false, 2);
}

#[test]
fn equivariant_layer_gradients_with_complex_blocks() {
    let t = toy_table();
    // Irrep `s` only in the output (its rows are bias-free zeros) ...
    check_linear(&IsoLayout::new(t.clone(), &[2, 0, 3]), &IsoLayout::new(t.clone(), &[3, 2, 1]), true, 3);
    // ... and only in the input (its rows get zero gradient); no trivial irrep in the output.
    check_linear(&IsoLayout::new(t.clone(), &[1, 2, 2]), &IsoLayout::new(t.clone(), &[0, 0, 3]), true, 4);
}

#[test]
fn equivariant_layer_has_the_block_structure() {
    // The dense matrix of an IsoLinear is Theta_1 (x) I + Theta_2 (x) J on the complex block and
    // zero between different irreps.
    let t = toy_table();
    let (li, lo) = (IsoLayout::new(t.clone(), &[1, 1, 2]), IsoLayout::new(t.clone(), &[2, 1, 3]));
    let lin = IsoLinear::new(&li, &lo, false, &mut Offsets::default());
    let params = randn(&mut rng(5), lin.param_range().len());
    let w = lin.dense_matrix(&params);
    let (di, dout) = (li.dim(), lo.dim());
    let irrep_of = |l: &IsoLayout, r: usize| {
        l.blocks().iter().find(|b| (b.offset..b.offset + b.dim()).contains(&r)).unwrap().irrep
    };
    for c in 0..di {
        for r in 0..dout {
            if irrep_of(&li, c) != irrep_of(&lo, r) {
                assert_eq!(w[c * dout + r], 0.0);
            }
        }
    }
    // On the complex block, component rows (i = 0, 1) relate by J: W[(a,0),(b,0)] = W[(a,1),(b,1)]
    // and W[(a,0),(b,1)] = -W[(a,1),(b,0)].
    let (bi, bo) = (li.block(2).unwrap(), lo.block(2).unwrap());
    for a in 0..bo.mult {
        for b in 0..bi.mult {
            let at = |i: usize, j: usize| w[bi.row(b, j) * dout + bo.row(a, i)];
            assert_eq!(at(0, 0), at(1, 1));
            assert_eq!(at(0, 1), -at(1, 0));
        }
    }
    assert_eq!(lin.macs_per_sample(), 2 + 1 + 3 * 2 * 4);
}

#[test]
fn identity_init_is_the_identity() {
    let t = toy_table();
    let l = IsoLayout::new(t, &[2, 1, 3]);
    let lin = IsoLinear::new(&l, &l, true, &mut Offsets::default());
    let mut params = vec![7.0; lin.param_range().len()];
    lin.init_identity(&mut params);
    let x = randn(&mut rng(6), l.dim() * 3);
    let mut y = vec![0.0; l.dim() * 3];
    let dense = expanded(&lin, &params);
    lin.forward(
        Weights::new(&params, &dense),
        feature_major(&x, l.dim(), 3),
        feature_major_mut(&mut y, l.dim(), 3),
        Par::Seq,
    );
    assert_eq!(x, y);
}

#[test]
fn activation_gradients() {
    for act in [Activation::Elu, Activation::Relu] {
        // Stay away from the kink at 0 for ReLU.
        let x: Vec<f64> =
            randn(&mut rng(7), 40).into_iter().map(|v| if v.abs() < 0.05 { v + 0.1 } else { v } * 2.0).collect();
        let w = randn(&mut rng(8), 40);
        let f = |x: &[f64]| {
            let mut y = x.to_vec();
            act.forward(&mut y);
            y.iter().zip(&w).map(|(a, b)| a * b).sum::<f64>()
        };
        let mut y = x.clone();
        act.forward(&mut y);
        let mut g = w.clone();
        act.backward(&y, &mut g);
        check_grad(&format!("{act:?}"), &x, &g, f, 1e-7);
    }
}

fn toy_regular(copies: usize, seed: u64) -> (IsoLayout, Arc<RegularBasis<f64>>) {
    let t = toy_table();
    let one = [1, 1, 1];
    let layout = IsoLayout::new(t, &one).repeated(copies);
    let perm = layout.permutation_from_copy_major(&one, copies);
    let q = random_orthogonal(4, seed);
    (layout, Arc::new(RegularBasis::new(4, copies, &q, perm)))
}

#[test]
fn change_of_basis_is_orthogonal_and_a_permutation_of_blocks() {
    let (layout, basis) = toy_regular(3, 9);
    let n = 5;
    let x = randn(&mut rng(10), layout.dim() * n);
    let mut y = vec![0.0; x.len()];
    let mut back = vec![0.0; x.len()];
    basis.to_iso(&x, &mut y, n);
    basis.from_iso(&y, &mut back, n);
    for (a, b) in x.iter().zip(&back) {
        assert!((a - b).abs() < 1e-12);
    }
    let norm = |v: &[f64]| v.iter().map(|a| a * a).sum::<f64>();
    assert!((norm(&x) - norm(&y)).abs() < 1e-10);
}

/// A plain MLP through the widths `widths`, activation `acts[l]` after linear map `l`, with its
/// number of parameters.
pub(crate) fn plain_net<T: crate::real::Real>(widths: &[usize], acts: &[Activation]) -> (Net<T>, usize) {
    assert_eq!(acts.len() + 2, widths.len(), "an activation between every two linear maps");
    let mut at = Offsets::default();
    let mut ops = Vec::new();
    for (l, w) in widths.windows(2).enumerate() {
        ops.push(Op::Linear(IsoLinear::new(&IsoLayout::plain(w[0]), &IsoLayout::plain(w[1]), true, &mut at)));
        if let Some(&a) = acts.get(l) {
            ops.push(Op::Act(a));
        }
    }
    (Net::new(widths[0], ops), at.params)
}

/// A small eDAE-like network: iso -> (regular hidden, activation in the group basis) -> iso.
pub(crate) fn toy_net(act: Activation) -> (Net<f64>, usize, usize) {
    let t = toy_table();
    let input = IsoLayout::new(t.clone(), &[1, 2, 1]);
    let output = IsoLayout::new(t, &[2, 0, 1]);
    let (hid, basis) = toy_regular(2, 11);
    let mut at = Offsets::default();
    let mut ops = Vec::new();
    let mut prev = input.clone();
    for l in 0..3 {
        let out = if l == 2 { output.clone() } else { hid.clone() };
        ops.push(Op::Linear(IsoLinear::new(&prev, &out, true, &mut at)));
        if l < 2 {
            ops.push(Op::RegularAct(basis.clone(), act));
        }
        prev = out;
    }
    (Net::new(input.dim(), ops), at.params, at.dense)
}

fn net_dense(net: &Net<f64>, p: &[f64], nd: usize) -> Vec<f64> {
    let mut dense = vec![0.0; nd];
    for l in net.linears() {
        l.expand(p, &mut dense);
    }
    dense
}

#[test]
fn network_gradients() {
    for (seed, act) in [(12, Activation::Elu), (13, Activation::Relu)] {
        let (net, np, nd) = toy_net(act);
        let n = 6;
        let (di, dout) = (net.input_dim(), net.output_dim());
        let mut r = rng(seed);
        let params = randn(&mut r, np);
        let x = randn(&mut r, di * n);
        let w = randn(&mut r, dout * n);
        let mut ws = net.workspace(n);
        let mut ws2 = net.workspace(n);
        let mut objective = |p: &[f64], x: &[f64]| {
            let mut y = vec![0.0; dout * n];
            let dense = net_dense(&net, p, nd);
            net.forward(
                Weights::new(p, &dense),
                feature_major(x, di, n),
                feature_major_mut(&mut y, dout, n),
                &mut ws2,
                Par::Seq,
            );
            y.iter().zip(&w).map(|(a, b)| a * b).sum::<f64>()
        };
        let dense = net_dense(&net, &params, nd);
        let wt = Weights::new(&params, &dense);
        let mut y = vec![0.0; dout * n];
        net.forward(wt, feature_major(&x, di, n), feature_major_mut(&mut y, dout, n), &mut ws, Par::Seq);
        let mut grads = vec![0.0; np];
        let mut dx = vec![0.0; x.len()];
        let dxm = Some((feature_major_mut(&mut dx, di, n), Accum::Replace));
        let pass = Backprop { x: feature_major(&x, di, n), dy: feature_major(&w, dout, n), dx: dxm };
        net.backward(wt, &mut grads, pass, &mut ws, Par::Seq);
        check_grad("net params", &params, &grads, |p| objective(p, &x), 1e-6);
        check_grad("net input", &x, &dx, |xx| objective(&params, xx), 1e-6);
    }
}

#[test]
fn dense_network_gradients_with_the_fused_bias() {
    // A plain MLP: the bias is added in the activation's pass and its gradient summed in the
    // activation's backward pass.
    let (net, np) = plain_net::<f64>(&[3, 5, 5, 2], &[Activation::Elu, Activation::Relu]);
    let n = 5;
    let mut r = rng(14);
    let params = randn(&mut r, np);
    let x = randn(&mut r, 3 * n);
    let w = randn(&mut r, 2 * n);
    let mut ws = net.workspace(n);
    let mut ws2 = net.workspace(n);
    let mut objective = |p: &[f64], x: &[f64]| {
        let mut y = vec![0.0; 2 * n];
        net.forward(Weights::new(p, &[]), feature_major(x, 3, n), feature_major_mut(&mut y, 2, n), &mut ws2, Par::Seq);
        y.iter().zip(&w).map(|(a, b)| a * b).sum::<f64>()
    };
    let wt = Weights::new(&params, &[]);
    let mut y = vec![0.0; 2 * n];
    net.forward(wt, feature_major(&x, 3, n), feature_major_mut(&mut y, 2, n), &mut ws, Par::Seq);
    let mut grads = vec![0.0; np];
    let mut dx = vec![0.0; x.len()];
    let dxm = Some((feature_major_mut(&mut dx, 3, n), Accum::Replace));
    let pass = Backprop { x: feature_major(&x, 3, n), dy: feature_major(&w, 2, n), dx: dxm };
    net.backward(wt, &mut grads, pass, &mut ws, Par::Seq);
    check_grad("mlp params", &params, &grads, |p| objective(p, &x), 1e-6);
    check_grad("mlp input", &x, &dx, |xx| objective(&params, xx), 1e-6);
}

/// Values in `[-4, 4]`, and exact zeros and tiny values where the activations bend.
fn awkward(n: usize, seed: u64) -> Vec<f64> {
    randn(&mut rng(seed), n)
        .into_iter()
        .enumerate()
        .map(|(i, v)| match i % 11 {
            0 => 0.0,
            1 => v * 1e-6,
            2 => -90.0 + v,
            _ => 4.0 * v,
        })
        .collect()
}

/// The rows of `v` (`n` values each) `ld` apart, the padding NaN (which no kernel may read or
/// write).
fn padded(v: &[f32], n: usize, ld: usize) -> Vec<f32> {
    v.chunks_exact(n).flat_map(|r| r.iter().copied().chain(std::iter::repeat_n(f32::NAN, ld - n))).collect()
}

/// The rows of a [`padded`] buffer, after checking that its padding is still NaN.
fn unpadded(v: &[f32], n: usize, ld: usize) -> Vec<f32> {
    assert!(v.chunks_exact(ld).all(|r| r[n..].iter().all(|x| x.is_nan())), "padding written");
    v.chunks_exact(ld).flat_map(|r| r[..n].iter().copied()).collect()
}

#[test]
fn simd_activations_match_the_scalar_reference() {
    // f32 runs the SIMD kernels (polynomial exp), f64 the scalar code: they agree to f32
    // rounding, tails (n not a multiple of the vector width) included.
    for act in [Activation::Elu, Activation::Relu] {
        for n in [1, 7, 16, 37, 64] {
            let rows = 3;
            let x = awkward(rows * n, n as u64);
            let bias = [0.25, -0.5, 0.0];
            let mut v64 = x.clone();
            act.forward_rows(&mut v64, n, n, Some(&bias));
            let mut v32: Vec<f32> = x.iter().map(|&v| v as f32).collect();
            let b32: Vec<f32> = bias.iter().map(|&v| v as f32).collect();
            act.forward_rows(&mut v32, n, n, Some(&b32));
            for (a, b) in v32.iter().zip(&v64) {
                assert!((*a as f64 - b).abs() <= 1e-6 * (1.0 + b.abs()), "{act:?} forward n={n}: {a} vs {b}");
            }
            let g = awkward(rows * n, 100 + n as u64);
            let (mut g64, mut db64) = (g.clone(), vec![0.5; rows]);
            act.backward_rows(&v64, &mut g64, n, n, Some(&mut db64));
            let mut g32: Vec<f32> = g.iter().map(|&v| v as f32).collect();
            let mut db32 = vec![0.5f32; rows];
            act.backward_rows(&v32, &mut g32, n, n, Some(&mut db32));
            for (a, b) in g32.iter().zip(&g64).chain(db32.iter().zip(&db64)) {
                assert!((*a as f64 - b).abs() <= 1e-5 * (1.0 + b.abs()), "{act:?} backward n={n}: {a} vs {b}");
            }
            // Rows `ld > n` apart: the same values, the padding untouched.
            let ld = n + 5;
            let mut vp = padded(&x.iter().map(|&v| v as f32).collect::<Vec<_>>(), n, ld);
            act.forward_rows(&mut vp, n, ld, Some(&b32));
            assert_eq!(unpadded(&vp, n, ld), v32, "{act:?} forward n={n} ld={ld}");
            let mut gp = padded(&g.iter().map(|&v| v as f32).collect::<Vec<_>>(), n, ld);
            let mut dbp = vec![0.5f32; rows];
            act.backward_rows(&vp, &mut gp, n, ld, Some(&mut dbp));
            assert_eq!((unpadded(&gp, n, ld), dbp), (g32, db32), "{act:?} backward n={n} ld={ld}");
        }
    }
    // NaN propagates through both.
    let mut v = [f32::NAN, -1.0];
    Activation::Elu.forward(&mut v);
    assert!(v[0].is_nan());
    let mut v = [f32::NAN, -1.0];
    Activation::Relu.forward(&mut v);
    assert!(v[0].is_nan());
}

#[test]
fn fused_change_of_basis_matches_the_separate_steps() {
    // act_forward = to_iso(act(from_iso(x))) with the group-element activations kept, and its
    // backward = to_iso(act'(y) from_iso(dout)); f32 (SIMD, G = 4) against f64 (scalar).
    for act in [Activation::Elu, Activation::Relu] {
        for n in [3, 16, 21] {
            let (layout, b64) = toy_regular(3, 15);
            let d = layout.dim();
            let q = random_orthogonal(4, 15);
            let perm = layout.permutation_from_copy_major(&[1, 1, 1], 3);
            let b32 = RegularBasis::<f32>::new(4, 3, &q, perm);
            let x = awkward(d * n, 16);
            let dout = randn(&mut rng(17), d * n);
            // Separate steps in f64.
            let mut grp = vec![0.0; d * n];
            b64.from_iso(&x, &mut grp, n);
            act.forward(&mut grp);
            let mut want = vec![0.0; d * n];
            b64.to_iso(&grp, &mut want, n);
            let mut gg = vec![0.0; d * n];
            b64.from_iso(&dout, &mut gg, n);
            act.backward(&grp, &mut gg);
            let mut want_back = vec![0.0; d * n];
            b64.to_iso(&gg, &mut want_back, n);
            // Fused, both precisions.
            let (mut y64, mut out64, mut din64) = (vec![0.0; d * n], vec![0.0; d * n], vec![0.0; d * n]);
            b64.act_forward(act, &x, &mut y64, &mut out64, (n, n));
            b64.act_backward(act, &y64, &dout, &mut din64, (n, n));
            let f32s = |v: &[f64]| v.iter().map(|&a| a as f32).collect::<Vec<f32>>();
            let (mut y32, mut out32, mut din32) = (vec![0.0f32; d * n], vec![0.0f32; d * n], vec![0.0f32; d * n]);
            b32.act_forward(act, &f32s(&x), &mut y32, &mut out32, (n, n));
            b32.act_backward(act, &y32, &f32s(&dout), &mut din32, (n, n));
            // Rows `ld > n` apart: the same bits, the padding untouched.
            let ld = n + 13;
            let (xp, doutp) = (padded(&f32s(&x), n, ld), padded(&f32s(&dout), n, ld));
            let (mut yp, mut outp, mut dinp) = (padded(&y32, n, ld), padded(&out32, n, ld), padded(&din32, n, ld));
            yp.iter_mut().chain(&mut outp).chain(&mut dinp).for_each(|v| *v = if v.is_nan() { *v } else { 0.0 });
            b32.act_forward(act, &xp, &mut yp, &mut outp, (n, ld));
            b32.act_backward(act, &yp, &doutp, &mut dinp, (n, ld));
            for (what, got, want) in
                [("forward", &outp, &out32), ("activations", &yp, &y32), ("backward", &dinp, &din32)]
            {
                assert_eq!(&unpadded(got, n, ld), want, "{act:?} {what} n={n} ld={ld}");
            }
            for (what, got, want) in
                [("forward", &out64, &want), ("activations", &y64, &grp), ("backward", &din64, &want_back)]
            {
                for (a, b) in got.iter().zip(want.iter()) {
                    assert!((a - b).abs() < 1e-12, "{act:?} f64 {what}: {a} vs {b}");
                }
            }
            for (what, got, want) in
                [("forward", &out32, &want), ("activations", &y32, &grp), ("backward", &din32, &want_back)]
            {
                for (a, b) in got.iter().zip(want.iter()) {
                    assert!((*a as f64 - b).abs() < 1e-4 * (1.0 + b.abs()), "{act:?} f32 {what} n={n}: {a} vs {b}");
                }
            }
        }
    }
}
