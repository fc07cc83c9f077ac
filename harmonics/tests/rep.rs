//! Representation constructors, their validation, and signed permutations.

mod common;

use dha_harmonics::{Group, HarmonicsError, MAX_ENTRIES, Representation, SignedPermutation};
use nalgebra::DMatrix;
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn is_homomorphism(rep: &Representation) -> bool {
    let g = rep.group();
    g.elements().all(|a| {
        g.elements()
            .all(|b| common::max_abs_diff(&(rep.matrix(a) * rep.matrix(b)), rep.matrix(g.compose(a, b))) < 1e-12)
    })
}

#[test]
fn signed_permutation_convention() {
    // (P x)[i] = sign[i] x[perm[i]]
    let p = SignedPermutation::new(vec![2, 0, 1], vec![1, -1, 1]).unwrap();
    let x = nalgebra::DVector::from_row_slice(&[10.0, 20.0, 30.0]);
    assert_eq!((p.matrix() * x).as_slice(), &[30.0, -10.0, 20.0]);
    assert_eq!(p.dim(), 3);
    assert_eq!(p.perm(), &[2, 0, 1]);
    assert_eq!(p.sign(), &[1, -1, 1]);
    for (perm, sign, expected) in [
        (vec![], vec![], "empty"),
        (vec![0, 0], vec![1, 1], "repeated"),
        (vec![0, 2], vec![1, 1], "out of range"),
        (vec![0, 1], vec![1], "length"),
        (vec![0, 1], vec![1, 0], "not 1 or -1"),
    ] {
        let msg = SignedPermutation::new(perm, sign).unwrap_err().to_string();
        assert!(msg.contains(expected), "{msg}");
    }
}

#[test]
fn regular_representation_is_a_faithful_permutation_representation() {
    for g in common::groups_under_test() {
        let rep = Representation::regular(&g).unwrap();
        assert_eq!(rep.dim(), g.order());
        assert!(is_homomorphism(&rep));
        let chi = rep.character();
        assert_eq!(chi[0], g.order() as f64);
        assert!(chi[1..].iter().all(|&c| c == 0.0));
    }
    let big = Group::parse("C400").unwrap();
    assert!(matches!(Representation::regular(&big), Err(HarmonicsError::TooLarge { limit: MAX_ENTRIES, .. })));
}

#[test]
fn from_generators_builds_the_homomorphism_and_checks_relations() {
    // D4 acting on the square's vertices as signed permutations of R^2: r = quarter turn, s = flip
    let d4 = Group::parse("D4").unwrap();
    let r = SignedPermutation::new(vec![1, 0], vec![-1, 1]).unwrap();
    let s = SignedPermutation::new(vec![0, 1], vec![1, -1]).unwrap();
    let rep = Representation::from_signed_permutations(&d4, &[r.clone(), s.clone()]).unwrap();
    assert!(is_homomorphism(&rep));
    assert_eq!(rep.multiplicities().unwrap(), [0, 0, 0, 0, 1]);
    // C4 x C2 is abelian, and these images do not commute
    let c4c2 = Group::parse("C4xC2").unwrap();
    let e = Representation::from_signed_permutations(&c4c2, &[r.clone(), s]).unwrap_err();
    assert!(matches!(e, HarmonicsError::NotARepresentation { .. }), "{e}");
    // wrong number of images
    assert!(matches!(Representation::from_signed_permutations(&d4, &[r]), Err(HarmonicsError::Shape(_))));
    // the trivial group has no generators
    let c1 = Group::parse("C1").unwrap();
    assert!(matches!(Representation::from_generators(&c1, &[]), Err(HarmonicsError::Shape(_))));
    let trivial = Representation::trivial(&c1, 3).unwrap();
    assert_eq!(trivial.multiplicities().unwrap(), [3]);
    assert!(Representation::trivial(&c1, 0).is_err());
}

#[test]
fn new_validates() {
    let c2 = Group::parse("C2").unwrap();
    let flip = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 1.0, 0.0]);
    let id = DMatrix::identity(2, 2);
    assert!(Representation::new(&c2, vec![id.clone(), flip.clone()]).is_ok());
    let cases: [(Vec<DMatrix<f64>>, &str); 5] = [
        (vec![id.clone()], "1 matrices"),
        (vec![id.clone(), DMatrix::identity(3, 3)], "expected 2x2"),
        (vec![id.clone(), DMatrix::from_row_slice(2, 2, &[1.0, 1.0, 0.0, 1.0])], "not orthogonal"),
        (vec![flip.clone(), flip.clone()], "rho(identity)"),
        (vec![id.clone(), DMatrix::from_row_slice(2, 2, &[0.0, -1.0, 1.0, 0.0])], "rho(1) rho(1)"),
    ];
    for (matrices, expected) in cases {
        let msg = Representation::new(&c2, matrices).unwrap_err().to_string();
        assert!(msg.contains(expected), "{expected}: {msg}");
    }
    let nan = DMatrix::from_element(2, 2, f64::NAN);
    assert!(Representation::new(&c2, vec![id, nan]).is_err());
}

#[test]
fn direct_sums_and_conjugation() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let d3 = Group::parse("D3").unwrap();
    let parts: Vec<Representation> = (0..3).map(|k| Representation::irrep(&d3, k).unwrap()).collect();
    let sum = Representation::direct_sum(&parts).unwrap();
    assert_eq!(sum.dim(), 4);
    assert_eq!(sum.multiplicities().unwrap(), [1, 1, 1]);
    assert!(is_homomorphism(&sum));
    let q = common::random_orthogonal(4, &mut rng);
    let conj = sum.conjugated(&q).unwrap();
    assert!(is_homomorphism(&conj));
    assert!(common::max_abs_diff(&(q.transpose() * conj.matrix(3) * &q), sum.matrix(3)) < 1e-14);
    assert!(matches!(sum.conjugated(&DMatrix::from_element(4, 4, 1.0)), Err(HarmonicsError::NotOrthogonal { .. })));
    assert!(matches!(sum.conjugated(&DMatrix::identity(3, 3)), Err(HarmonicsError::Shape(_))));
    let c6 = Representation::regular(&Group::parse("C6").unwrap()).unwrap();
    assert!(matches!(Representation::direct_sum([&sum, &c6]), Err(HarmonicsError::GroupMismatch(..))));
    assert!(Representation::direct_sum(std::iter::empty::<&Representation>()).is_err());
    assert!(Representation::irrep(&d3, 3).is_err());
}

proptest! {
    #[test]
    fn random_signed_permutation_actions_of_c2(
        perm in Just((0..6).collect::<Vec<usize>>()).prop_shuffle(),
        signs in proptest::collection::vec(prop_oneof![Just(1i8), Just(-1i8)], 6),
    ) {
        // an involution built from a random signed permutation p: p (+) p^-1 swapped blocks
        let p = SignedPermutation::new(perm, signs).unwrap().matrix();
        let mut m = DMatrix::zeros(12, 12);
        m.view_mut((0, 6), (6, 6)).copy_from(&p);
        m.view_mut((6, 0), (6, 6)).copy_from(&p.transpose());
        let c2 = Group::parse("C2").unwrap();
        let rep = Representation::from_generators(&c2, &[m]).unwrap();
        prop_assert_eq!(rep.multiplicities().unwrap(), vec![6, 6]);
    }
}
