//! Equivariant linear maps: commutation, dimension, projection, adjoint, layout.

mod common;

use dha_harmonics::{Group, HarmonicsError, HomSpace, IrrepType, IsotypicDecomposition, Representation, Robot};
use nalgebra::DMatrix;
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A random direct sum of irreps (each `0..=max_copies` times), rotated by a random orthogonal matrix.
fn random_rep(g: &Group, max_copies: usize, rng: &mut impl Rng) -> Representation {
    let irreps = g.irreps().unwrap();
    let mut parts = Vec::new();
    for k in 0..irreps.len() {
        for _ in 0..rng.random_range(0..=max_copies) {
            parts.push(Representation::irrep(g, k).unwrap());
        }
    }
    if parts.is_empty() {
        parts.push(Representation::irrep(g, rng.random_range(0..irreps.len())).unwrap());
    }
    let sum = Representation::direct_sum(&parts).unwrap();
    sum.conjugated(&common::random_orthogonal(sum.dim(), rng)).unwrap()
}

fn group_average(rep_in: &Representation, rep_out: &Representation, m: &DMatrix<f64>) -> DMatrix<f64> {
    let mut avg = DMatrix::zeros(m.nrows(), m.ncols());
    for g in rep_in.group().elements() {
        avg += rep_out.matrix(g) * m * rep_in.matrix(g).transpose();
    }
    avg / rep_in.group().order() as f64
}

fn check(rep_in: &Representation, rep_out: &Representation, rng: &mut impl Rng) {
    let (din, dout) = (IsotypicDecomposition::new(rep_in).unwrap(), IsotypicDecomposition::new(rep_out).unwrap());
    let hom = HomSpace::new(&din, &dout).unwrap();
    let tol = common::tol(rep_in.dim().max(rep_out.dim())) * 10.0;
    let g = rep_in.group();

    // dimension: the formula over blocks, and the character inner product
    let irreps = g.irreps().unwrap();
    let (mi, mo) = (rep_in.multiplicities().unwrap(), rep_out.multiplicities().unwrap());
    let formula: usize =
        irreps.iter().enumerate().map(|(k, irrep)| mi[k] * mo[k] * irrep.kind().endomorphism_dim()).sum();
    assert_eq!(hom.num_params(), formula);
    let (ci, co) = (rep_in.character(), rep_out.character());
    let inner = ci.iter().zip(&co).map(|(a, b)| a * b).sum::<f64>() / g.order() as f64;
    assert!((inner - formula as f64).abs() < 1e-9, "dim Hom = <chi_in, chi_out>");

    // every basis element commutes; the basis is orthogonal with squared norms d_k
    let basis = hom.basis();
    assert_eq!(basis.len(), hom.num_params());
    for (p, w) in basis.iter().enumerate() {
        for e in g.elements() {
            let err = common::max_abs_diff(&(rep_out.matrix(e) * w), &(w * rep_in.matrix(e)));
            assert!(err < tol, "{g}: basis element {p} does not commute with rho({e}): {err:e}");
        }
    }
    for block in hom.blocks() {
        for p in block.param_offset()..block.param_offset() + block.num_params() {
            assert!((basis[p].norm_squared() - block.irrep_dim() as f64).abs() < tol);
            for q in 0..p {
                assert!(basis[p].dot(&basis[q]).abs() < tol, "basis elements {p} and {q} not orthogonal");
            }
        }
    }

    // projection: equals the group average, idempotent, equivariant image, fixes equivariant maps
    let m = common::gaussian(rep_out.dim(), rep_in.dim(), rng);
    let p = hom.project(&m).unwrap();
    assert!(common::max_abs_diff(&p, &group_average(rep_in, rep_out, &m)) < tol, "projection = group average");
    assert!(common::max_abs_diff(&hom.project(&p).unwrap(), &p) < tol, "idempotent");
    for e in g.elements() {
        assert!(common::max_abs_diff(&(rep_out.matrix(e) * &p), &(&p * rep_in.matrix(e))) < tol);
    }
    let theta: Vec<f64> = (0..hom.num_params()).map(|_| rng.random_range(-1.0..1.0)).collect();
    let w = hom.matrix(&theta).unwrap();
    assert!(common::max_abs_diff(&hom.project(&w).unwrap(), &w) < tol);
    let back = hom.coordinates(&w).unwrap();
    assert!(theta.iter().zip(&back).all(|(a, b)| (a - b).abs() < tol), "coordinates invert matrix");

    // adjoint: <W(theta), G> = <theta, adjoint(G)>
    let grad = common::gaussian(rep_out.dim(), rep_in.dim(), rng);
    let lhs = w.dot(&grad);
    let rhs: f64 = theta.iter().zip(hom.adjoint(&grad).unwrap()).map(|(a, b)| a * b).sum();
    assert!((lhs - rhs).abs() < tol * (1.0 + lhs.abs()), "adjoint: {lhs} vs {rhs}");

    // isotypic form: W = Q_out B Q_in^T
    let b = hom.isotypic_matrix(&theta).unwrap();
    assert!(common::max_abs_diff(&(dout.q() * &b * din.q().transpose()), &w) < tol);
}

#[test]
fn equivariant_maps_between_random_representations() {
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    for g in common::groups_under_test() {
        let a = random_rep(&g, 2, &mut rng);
        let b = random_rep(&g, 2, &mut rng);
        check(&a, &b, &mut rng);
        check(&a, &a, &mut rng);
    }
}

#[test]
fn regular_to_robot_state_and_back() {
    let mut rng = ChaCha8Rng::seed_from_u64(46);
    let robot = Robot::builtin("mini_cheetah").unwrap();
    for label in ["K4xC2", "K4", "C2"] {
        let state = robot.representation(label).unwrap();
        let regular = Representation::regular(state.group()).unwrap();
        let hidden = Representation::direct_sum([&regular, &regular, &regular]).unwrap();
        check(&hidden, state, &mut rng);
        check(state, &hidden, &mut rng);
    }
}

#[test]
fn documented_parameter_layout() {
    // C5: blocks of types real, complex, complex. B's block k, sub-block (i, j) is
    // sum_s Theta_{k,s}[i, j] E_{k,s}, with theta[offset + s m_out m_in + i m_in + j].
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let g = Group::parse("C5").unwrap();
    let regular = Representation::regular(&g).unwrap();
    let rep_in = Representation::direct_sum([&regular, &regular]).unwrap();
    let rep_out = Representation::direct_sum([&regular, &regular, &regular]).unwrap();
    let (din, dout) = (IsotypicDecomposition::new(&rep_in).unwrap(), IsotypicDecomposition::new(&rep_out).unwrap());
    let hom = HomSpace::new(&din, &dout).unwrap();
    let theta: Vec<f64> = (0..hom.num_params()).map(|_| rng.random_range(-1.0..1.0)).collect();
    let b = hom.isotypic_matrix(&theta).unwrap();
    let mut expected = DMatrix::zeros(b.nrows(), b.ncols());
    let irreps = g.irreps().unwrap();
    assert_eq!(hom.blocks().len(), 3);
    for block in hom.blocks() {
        let irrep = &irreps[block.irrep()];
        let (d, mi, mo) = (block.irrep_dim(), block.multiplicity_in(), block.multiplicity_out());
        assert_eq!((mi, mo), (2 * d / irrep.kind().endomorphism_dim(), 3 * d / irrep.kind().endomorphism_dim()));
        let theta_s =
            |s: usize| DMatrix::from_row_slice(mo, mi, &theta[block.param_offset() + s * mo * mi..][..mo * mi]);
        let sub = match block.kind() {
            IrrepType::Real => theta_s(0).kronecker(&DMatrix::identity(d, d)),
            IrrepType::Complex => {
                let j = irrep.complex_structure().unwrap();
                theta_s(0).kronecker(&DMatrix::identity(d, d)) + theta_s(1).kronecker(j)
            }
            IrrepType::Quaternionic => unreachable!(),
        };
        expected.view_mut((block.offset_out(), block.offset_in()), (mo * d, mi * d)).copy_from(&sub);
    }
    assert_eq!(b, expected);
    let total: usize = hom.blocks().iter().map(|b| b.num_params()).sum();
    assert_eq!(total, hom.num_params());
}

#[test]
fn identity_parameters_give_the_identity() {
    let robot = Robot::builtin("mini_cheetah").unwrap();
    let dec = IsotypicDecomposition::new(robot.representation("K4xC2").unwrap()).unwrap();
    let hom = HomSpace::new(&dec, &dec).unwrap();
    let w = hom.matrix(&hom.identity_params().unwrap()).unwrap();
    assert!(common::max_abs_diff(&w, &DMatrix::identity(46, 46)) < 1e-13);
    let regular = IsotypicDecomposition::new(&Representation::regular(dec.representation().group()).unwrap()).unwrap();
    assert!(matches!(HomSpace::new(&dec, &regular).unwrap().identity_params(), Err(HarmonicsError::Shape(_))));
}

#[test]
fn misuse_is_an_error() {
    let c3 = Group::parse("C3").unwrap();
    let c4 = Group::parse("C4").unwrap();
    let a = IsotypicDecomposition::new(&Representation::regular(&c3).unwrap()).unwrap();
    let b = IsotypicDecomposition::new(&Representation::regular(&c4).unwrap()).unwrap();
    assert!(matches!(HomSpace::new(&a, &b), Err(HarmonicsError::GroupMismatch(..))));
    let hom = HomSpace::new(&a, &a).unwrap();
    assert!(matches!(hom.matrix(&[1.0]), Err(HarmonicsError::ParameterLength { got: 1, expected: 3 })));
    assert!(matches!(hom.project(&DMatrix::zeros(3, 4)), Err(HarmonicsError::Shape(_))));
    assert!(matches!(hom.adjoint(&DMatrix::zeros(4, 3)), Err(HarmonicsError::Shape(_))));
}

#[test]
fn maps_between_disjoint_irreps_are_zero() {
    // the sign irrep of C2 to the trivial one: Hom is {0}
    let g = Group::parse("C2").unwrap();
    let (triv, sign) = (Representation::irrep(&g, 0).unwrap(), Representation::irrep(&g, 1).unwrap());
    let hom = HomSpace::new(&IsotypicDecomposition::new(&sign).unwrap(), &IsotypicDecomposition::new(&triv).unwrap())
        .unwrap();
    assert_eq!(hom.num_params(), 0);
    assert_eq!(hom.project(&DMatrix::from_element(1, 1, 3.0)).unwrap(), DMatrix::zeros(1, 1));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]

    #[test]
    fn random_hom_spaces(index in 0usize..30, seed in any::<u64>()) {
        let groups = common::groups_under_test();
        let g = &groups[index % groups.len()];
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let a = random_rep(g, 2, &mut rng);
        let b = random_rep(g, 2, &mut rng);
        check(&a, &b, &mut rng);
    }
}
