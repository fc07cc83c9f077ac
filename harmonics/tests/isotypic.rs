//! The isotypic decomposition: exactness for regular representations, random conjugated direct
//! sums of irreps and the mini-cheetah state; subspace layout; projectors; determinism.

mod common;

use dha_harmonics::{Group, HarmonicsError, IsotypicDecomposition, Representation, Robot};
use nalgebra::DMatrix;
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Checks everything the decomposition promises, with tolerance `tol`.
fn check(dec: &IsotypicDecomposition, tol: f64) {
    let rep = dec.representation();
    let dim = rep.dim();
    let q = dec.q();
    let irreps = dec.irreps();
    assert!(common::max_abs_diff(&(q.transpose() * q), &DMatrix::identity(dim, dim)) < tol, "Q orthogonal");
    // block form with identical copies, built here independently of `block_form`
    for g in rep.group().elements() {
        let conj = q.transpose() * rep.matrix(g) * q;
        let mut expected = DMatrix::zeros(dim, dim);
        for s in dec.subspaces() {
            let psi = irreps[s.irrep()].matrix(g);
            for c in 0..s.multiplicity() {
                let o = s.offset() + c * s.irrep_dim();
                expected.view_mut((o, o), (s.irrep_dim(), s.irrep_dim())).copy_from(psi);
            }
        }
        let err = common::max_abs_diff(&conj, &expected);
        assert!(err < tol, "{}: Q^T rho({g}) Q differs from the block form by {err:e}", rep.group());
        assert_eq!(expected, dec.block_form(g));
    }
    assert!(dec.max_error() < tol);
    // layout: trivial first, then irrep order, contiguous, covering everything
    let mut offset = 0;
    for (i, s) in dec.subspaces().iter().enumerate() {
        assert_eq!(s.offset(), offset);
        assert_eq!(s.dim(), s.multiplicity() * irreps[s.irrep()].dim());
        assert!(s.multiplicity() > 0);
        if i > 0 {
            assert!(s.irrep() > dec.subspaces()[i - 1].irrep());
        }
        offset += s.dim();
    }
    assert_eq!(offset, dim);
    // multiplicities agree with characters
    let m = rep.multiplicities().unwrap();
    assert_eq!(dec.multiplicities(), m.as_slice());
    for s in dec.subspaces() {
        assert_eq!(m[s.irrep()], s.multiplicity());
    }
    // projectors: idempotent, equivariant, equal to the character formula, summing to I
    let n = rep.group().order() as f64;
    let mut sum = DMatrix::zeros(dim, dim);
    for (i, s) in dec.subspaces().iter().enumerate() {
        let p = dec.projector(i);
        let irrep = &irreps[s.irrep()];
        let mut formula = DMatrix::zeros(dim, dim);
        for g in rep.group().elements() {
            formula += rep.matrix(g) * irrep.characters()[g];
        }
        formula *= irrep.dim() as f64 / (irrep.kind().endomorphism_dim() as f64 * n);
        assert!(common::max_abs_diff(&p, &formula) < tol, "projector {i} vs character formula");
        assert!(common::max_abs_diff(&(&p * &p), &p) < tol);
        sum += p;
    }
    assert!(common::max_abs_diff(&sum, &DMatrix::identity(dim, dim)) < tol);
    // the invariant subspace is fixed by every rho(g)
    let inv = dec.invariant_basis();
    assert_eq!(inv.ncols(), m[0]);
    for g in rep.group().elements() {
        assert!(common::max_abs_diff(&(rep.matrix(g) * &inv), &inv) < tol);
    }
}

/// The tolerance of the exactness checks: 1e-12 for the spec's sizes, growing with dimension.
fn tol(dim: usize) -> f64 {
    1e-12_f64.max(1e-14 * dim as f64)
}

#[test]
fn regular_representations_decompose_exactly() {
    let mut worst: f64 = 0.0;
    for g in common::groups_under_test() {
        let rep = Representation::regular(&g).unwrap();
        let dec = IsotypicDecomposition::new(&rep).unwrap();
        check(&dec, tol(rep.dim()));
        worst = worst.max(dec.max_error());
    }
    eprintln!("worst regular-representation error: {worst:e}");
}

#[test]
fn spec_groups_decompose_to_1e_12() {
    for name in ["C5", "C10", "D4", "K4xC2"] {
        let rep = Representation::regular(&Group::parse(name).unwrap()).unwrap();
        let err = IsotypicDecomposition::new(&rep).unwrap().max_error();
        assert!(err < 1e-12, "{name}: {err:e}");
    }
}

/// A random direct sum of irreps of `g` (each irrep `0..=max_copies` times, at least one in
/// total), in a random order, conjugated by a random orthogonal matrix.
fn random_rep(g: &Group, max_copies: usize, rng: &mut impl Rng) -> (Representation, Vec<usize>) {
    let irreps = g.irreps().unwrap();
    let mut counts: Vec<usize> = irreps.iter().map(|_| rng.random_range(0..=max_copies)).collect();
    if counts.iter().all(|&c| c == 0) {
        counts[rng.random_range(0..irreps.len())] = 1;
    }
    let mut parts: Vec<Representation> = Vec::new();
    for (k, &c) in counts.iter().enumerate() {
        for _ in 0..c {
            parts.push(Representation::irrep(g, k).unwrap());
        }
    }
    // shuffle
    for i in (1..parts.len()).rev() {
        parts.swap(i, rng.random_range(0..=i));
    }
    let sum = Representation::direct_sum(&parts).unwrap();
    let q = common::random_orthogonal(sum.dim(), rng);
    (sum.conjugated(&q).unwrap(), counts)
}

#[test]
fn random_conjugated_direct_sums_decompose_exactly() {
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let mut worst: f64 = 0.0;
    for g in common::groups_under_test() {
        for _ in 0..3 {
            let (rep, counts) = random_rep(&g, 3, &mut rng);
            let dec = IsotypicDecomposition::new(&rep).unwrap();
            assert_eq!(dec.multiplicities(), counts.as_slice(), "{g}");
            check(&dec, tol(rep.dim()));
            worst = worst.max(dec.max_error());
        }
    }
    eprintln!("worst conjugated-sum error: {worst:e}");
}

#[test]
fn a_large_representation_decomposes_exactly() {
    // 127 = 25 copies of the regular representation of C5 plus two trivial copies, rotated
    let mut rng = ChaCha8Rng::seed_from_u64(127);
    let g = Group::parse("C5").unwrap();
    let regular = Representation::regular(&g).unwrap();
    let trivial = Representation::irrep(&g, 0).unwrap();
    let parts: Vec<&Representation> = std::iter::repeat_n(&regular, 25).chain([&trivial, &trivial]).collect();
    let sum = Representation::direct_sum(parts).unwrap();
    assert_eq!(sum.dim(), 127);
    let rep = sum.conjugated(&common::random_orthogonal(127, &mut rng)).unwrap();
    let dec = IsotypicDecomposition::new(&rep).unwrap();
    assert_eq!(dec.multiplicities(), &[27, 25, 25]);
    check(&dec, tol(127));
}

#[test]
fn mini_cheetah_state_decomposes_exactly() {
    let robot = Robot::builtin("mini_cheetah").unwrap();
    for label in ["K4xC2", "K4", "C2", "K4_sagittal_transversal"] {
        let rep = robot.representation(label).unwrap();
        assert_eq!(rep.dim(), 46);
        let dec = IsotypicDecomposition::new(rep).unwrap();
        check(&dec, 1e-12);
        assert!(dec.max_error() < 1e-12, "{label}: {:e}", dec.max_error());
    }
}

#[test]
fn decomposition_is_deterministic() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (rep, _) = random_rep(&Group::parse("D4xC3").unwrap(), 2, &mut rng);
    let a = IsotypicDecomposition::new(&rep).unwrap();
    let b = IsotypicDecomposition::new(&rep).unwrap();
    assert_eq!(a.q(), b.q());
}

#[test]
fn groups_without_closed_form_irreps_are_an_error() {
    // the rotations of the cube (S4): not a product of cyclic and dihedral groups
    let a = DMatrix::from_row_slice(3, 3, &[0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    let b = DMatrix::from_row_slice(3, 3, &[1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0]);
    let rep = Representation::generated_by(&[a, b], 100).unwrap();
    assert_eq!(rep.group().name(), "generated(order 24)");
    assert!(matches!(IsotypicDecomposition::new(&rep), Err(HarmonicsError::NoIrreps(_))));
}

#[test]
fn groups_generated_by_matrices_decompose_through_the_named_group_they_are() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    // (generators, expected group): reflections and rotations of R^5, conjugated at random
    let flip = |i: usize| {
        let mut m = DMatrix::<f64>::identity(5, 5);
        m[(i, i)] = -1.0;
        m
    };
    let mut swap = DMatrix::<f64>::zeros(5, 5);
    for (r, c) in [(0, 1), (1, 0), (2, 2), (3, 4), (4, 3)] {
        swap[(r, c)] = 1.0;
    }
    let quarter = {
        let mut m = DMatrix::<f64>::identity(5, 5);
        m[(0, 0)] = 0.0;
        m[(0, 1)] = -1.0;
        m[(1, 0)] = 1.0;
        m[(1, 1)] = 0.0;
        m
    };
    let cases: Vec<(Vec<DMatrix<f64>>, &str)> = vec![
        (vec![flip(0)], "C2"),
        (vec![flip(0), flip(2)], "K4"),
        (vec![flip(0), flip(2), flip(4)], "K4xC2"),
        (vec![swap.clone(), flip(2)], "K4"),
        (vec![quarter.clone(), flip(1)], "D4"),
        (vec![quarter, flip(3)], "C4xC2"),
    ];
    for (generators, expected) in cases {
        let q = common::random_orthogonal(5, &mut rng);
        let conjugated: Vec<_> = generators.iter().map(|m| q.transpose() * m * &q).collect();
        let rep = Representation::generated_by(&conjugated, 64).unwrap();
        assert_eq!(rep.group().name(), expected);
        let dec = IsotypicDecomposition::new(&rep).unwrap();
        check(&dec, tol(5));
        // every input matrix is one of the representation's matrices
        for m in &conjugated {
            assert!(rep.group().elements().any(|g| common::max_abs_diff(rep.matrix(g), m) < 1e-9));
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn random_sums_of_random_groups(index in 0usize..30, seed in any::<u64>(), copies in 1usize..4) {
        let groups = common::groups_under_test();
        let g = &groups[index % groups.len()];
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (rep, counts) = random_rep(g, copies, &mut rng);
        let dec = IsotypicDecomposition::new(&rep).unwrap();
        prop_assert_eq!(dec.multiplicities(), counts.as_slice());
        prop_assert!(dec.max_error() < tol(rep.dim()), "{}: {:e}", g, dec.max_error());
    }
}
