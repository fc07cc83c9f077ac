//! Gradient checks of every layer against central finite differences (f64).

use std::sync::Arc;

use faer::{Accum, Par};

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

fn check_linear(input: &IsoLayout, output: &IsoLayout, bias: bool, seed: u64) {
    let n = 7;
    let lin = IsoLinear::new(input, output, bias, 3);
    let np = 3 + lin.param_range().len();
    let mut r = rng(seed);
    let params = randn(&mut r, np);
    let x = randn(&mut r, input.dim() * n);
    let weights = randn(&mut r, output.dim() * n);
    let objective = |p: &[f64], x: &[f64]| {
        let mut y = vec![0.0; output.dim() * n];
        lin.forward(p, x, &mut y, n, Par::Seq);
        y.iter().zip(&weights).map(|(a, b)| a * b).sum::<f64>()
    };
    let mut grads = vec![0.0; np];
    let mut dx = vec![f64::NAN; input.dim() * n];
    lin.backward(&params, &mut grads, &x, &weights, Some((&mut dx, Accum::Replace)), n, Par::Seq);
    check_grad("linear params", &params, &grads, |p| objective(p, &x), 1e-7);
    check_grad("linear input", &x, &dx, |xx| objective(&params, xx), 1e-7);
    assert!(grads[..3].iter().all(|&g| g == 0.0), "gradient outside the layer's parameters");
    // Accumulating mode adds to what is there.
    let base = randn(&mut r, input.dim() * n);
    let mut acc = base.clone();
    let mut g2 = vec![0.0; np];
    lin.backward(&params, &mut g2, &x, &weights, Some((&mut acc, Accum::Add)), n, Par::Seq);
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
    let lin = IsoLinear::new(&li, &lo, false, 0);
    let params = randn(&mut rng(5), lin.param_range().len());
    let w = lin.dense_matrix(&params);
    let (di, dout) = (li.dim(), lo.dim());
    let irrep_of = |l: &IsoLayout, r: usize| l.blocks().iter().find(|b| (b.offset..b.offset + b.dim()).contains(&r)).unwrap().irrep;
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
    let lin = IsoLinear::new(&l, &l, true, 0);
    let mut params = vec![7.0; lin.param_range().len()];
    lin.init_identity(&mut params);
    let x = randn(&mut rng(6), l.dim() * 3);
    let mut y = vec![0.0; l.dim() * 3];
    lin.forward(&params, &x, &mut y, 3, Par::Seq);
    assert_eq!(x, y);
}

#[test]
fn activation_gradients() {
    for act in [Activation::Elu, Activation::Relu] {
        // Stay away from the kink at 0 for ReLU.
        let x: Vec<f64> = randn(&mut rng(7), 40).into_iter().map(|v| if v.abs() < 0.05 { v + 0.1 } else { v } * 2.0).collect();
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
    let mut tmp = vec![0.0; x.len()];
    basis.to_iso(&x, &mut y, &mut tmp, n, Par::Seq);
    basis.from_iso(&y, &mut back, &mut tmp, n, Par::Seq);
    for (a, b) in x.iter().zip(&back) {
        assert!((a - b).abs() < 1e-12);
    }
    let norm = |v: &[f64]| v.iter().map(|a| a * a).sum::<f64>();
    assert!((norm(&x) - norm(&y)).abs() < 1e-10);
}

/// A small eDAE-like network: iso -> (regular hidden, activation in the group basis) -> iso.
pub(crate) fn toy_net(act: Activation) -> (Net<f64>, usize) {
    let t = toy_table();
    let input = IsoLayout::new(t.clone(), &[1, 2, 1]);
    let output = IsoLayout::new(t, &[2, 0, 1]);
    let (hid, basis) = toy_regular(2, 11);
    let mut off = 0;
    let mut ops = Vec::new();
    let mut prev = input.clone();
    for l in 0..3 {
        let out = if l == 2 { output.clone() } else { hid.clone() };
        let lin = IsoLinear::new(&prev, &out, true, off);
        off += lin.param_range().len();
        ops.push(Op::Linear(lin));
        if l < 2 {
            ops.push(Op::FromIso(basis.clone()));
            ops.push(Op::Act(act));
            ops.push(Op::ToIso(basis.clone()));
        }
        prev = out;
    }
    (Net::new(input.dim(), ops), off)
}

#[test]
fn network_gradients() {
    for (seed, act) in [(12, Activation::Elu), (13, Activation::Relu)] {
        let (net, np) = toy_net(act);
        let n = 6;
        let mut r = rng(seed);
        let params = randn(&mut r, np);
        let x = randn(&mut r, net.input_dim() * n);
        let w = randn(&mut r, net.output_dim() * n);
        let mut ws = net.workspace(n);
        let mut ws2 = net.workspace(n);
        let mut objective = |p: &[f64], x: &[f64]| {
            let mut y = vec![0.0; net.output_dim() * n];
            net.forward(p, x, &mut y, n, &mut ws2, Par::Seq);
            y.iter().zip(&w).map(|(a, b)| a * b).sum::<f64>()
        };
        let mut y = vec![0.0; net.output_dim() * n];
        net.forward(&params, &x, &mut y, n, &mut ws, Par::Seq);
        let mut grads = vec![0.0; np];
        let mut dx = vec![0.0; x.len()];
        net.backward(&params, &mut grads, &x, &w, Some(&mut dx), n, &mut ws, Par::Seq);
        check_grad("net params", &params, &grads, |p| objective(p, &x), 1e-6);
        check_grad("net input", &x, &dx, |xx| objective(&params, xx), 1e-6);
    }
}
