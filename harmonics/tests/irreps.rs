//! Irreps: homomorphism, Schur orthogonality, types and complex structures, ids, the regular
//! representation.

mod common;

use std::collections::HashSet;

use dha_harmonics::{Group, IrrepType, Representation};
use nalgebra::DMatrix;

#[test]
fn irreps_are_orthogonal_homomorphisms() {
    for g in common::groups_under_test() {
        for irrep in g.irreps().unwrap() {
            let d = irrep.dim();
            let tol = common::tol(d);
            assert!(common::max_abs_diff(irrep.matrix(0), &DMatrix::identity(d, d)) < tol, "{}", irrep.id());
            for a in g.elements() {
                let m = irrep.matrix(a);
                assert!(common::max_abs_diff(&(m.transpose() * m), &DMatrix::identity(d, d)) < tol);
                for b in g.elements() {
                    let err = common::max_abs_diff(&(m * irrep.matrix(b)), irrep.matrix(g.compose(a, b)));
                    assert!(err < tol, "{}: psi({a}) psi({b}) != psi({a}{b}), error {err:e}", irrep.id());
                }
            }
        }
    }
}

#[test]
fn schur_orthogonality_of_characters() {
    for g in common::groups_under_test() {
        let irreps = g.irreps().unwrap();
        let n = g.order() as f64;
        for (i, a) in irreps.iter().enumerate() {
            for (j, b) in irreps.iter().enumerate() {
                let inner: f64 = a.characters().iter().zip(b.characters()).map(|(x, y)| x * y).sum::<f64>() / n;
                let expected = if i == j { a.kind().endomorphism_dim() as f64 } else { 0.0 };
                assert!((inner - expected).abs() < 1e-12, "{g}: <chi_{i}, chi_{j}> = {inner}, expected {expected}");
            }
        }
    }
}

#[test]
fn sum_of_squared_dimensions_over_endomorphism_dimensions_is_the_order() {
    for g in common::groups_under_test() {
        let total: usize = g.irreps().unwrap().iter().map(|k| k.dim() * k.dim() / k.kind().endomorphism_dim()).sum();
        assert_eq!(total, g.order(), "{g}");
    }
}

#[test]
fn regular_representation_contains_each_irrep_dim_over_s_times() {
    for g in common::groups_under_test() {
        let regular = Representation::regular(&g).unwrap();
        let m = regular.multiplicities().unwrap();
        for (irrep, &mk) in g.irreps().unwrap().iter().zip(&m) {
            assert_eq!(mk, irrep.dim() / irrep.kind().endomorphism_dim(), "{}", irrep.id());
        }
    }
}

#[test]
fn endomorphism_bases_commute_and_complex_structures_square_to_minus_identity() {
    for g in common::groups_under_test() {
        for irrep in g.irreps().unwrap() {
            let d = irrep.dim();
            let basis = irrep.endomorphism_basis();
            assert_eq!(basis.len(), irrep.kind().endomorphism_dim(), "{}", irrep.id());
            assert_eq!(basis[0], DMatrix::identity(d, d));
            for (s, e) in basis.iter().enumerate() {
                for t in 0..s {
                    assert!(e.dot(&basis[t]).abs() < 1e-14, "{}: E_{s} not orthogonal to E_{t}", irrep.id());
                }
                for a in g.elements() {
                    let psi = irrep.matrix(a);
                    assert!(common::max_abs_diff(&(psi * e), &(e * psi)) < common::tol(d), "{}", irrep.id());
                }
            }
            match irrep.kind() {
                IrrepType::Complex => {
                    let j = irrep.complex_structure().unwrap();
                    assert_eq!(j * j, -DMatrix::<f64>::identity(d, d), "{}", irrep.id());
                    assert_eq!(j.transpose(), -j);
                    assert_eq!(d % 2, 0);
                }
                IrrepType::Real => assert!(irrep.complex_structure().is_none()),
                IrrepType::Quaternionic => unreachable!("no quaternionic irreps for these groups"),
            }
        }
    }
}

#[test]
fn ids_are_unique_and_the_trivial_irrep_comes_first() {
    for g in common::groups_under_test() {
        let irreps = g.irreps().unwrap();
        let ids: HashSet<&str> = irreps.iter().map(|k| k.id()).collect();
        assert_eq!(ids.len(), irreps.len(), "{g}: ids unique");
        assert!(irreps.iter().all(|k| k.id().starts_with(&format!("{}:", g.name()))));
        assert_eq!(irreps[0].dim(), 1);
        assert!(irreps[0].characters().iter().all(|&c| c == 1.0), "{g}: irrep 0 is trivial");
        assert!(irreps[1..].iter().all(|k| k.characters().iter().any(|&c| (c - k.dim() as f64).abs() > 0.5)));
    }
}

fn summary(name: &str) -> Vec<(String, usize, &'static str)> {
    let g = Group::parse(name).unwrap();
    g.irreps().unwrap().iter().map(|k| (k.id().to_string(), k.dim(), k.kind().as_str())).collect()
}

fn owned(v: &[(&str, usize, &'static str)]) -> Vec<(String, usize, &'static str)> {
    v.iter().map(|&(id, d, t)| (id.to_string(), d, t)).collect()
}

#[test]
fn documented_ids_and_types() {
    assert_eq!(summary("C1"), owned(&[("C1:0", 1, "real")]));
    assert_eq!(summary("C5"), owned(&[("C5:0", 1, "real"), ("C5:1", 2, "complex"), ("C5:2", 2, "complex")]));
    assert_eq!(summary("C4"), owned(&[("C4:0", 1, "real"), ("C4:1", 2, "complex"), ("C4:2", 1, "real")]));
    assert_eq!(summary("D1"), owned(&[("D1:A1", 1, "real"), ("D1:A2", 1, "real")]));
    assert_eq!(
        summary("D2"),
        owned(&[("D2:A1", 1, "real"), ("D2:A2", 1, "real"), ("D2:B1", 1, "real"), ("D2:B2", 1, "real")])
    );
    assert_eq!(summary("D3"), owned(&[("D3:A1", 1, "real"), ("D3:A2", 1, "real"), ("D3:E1", 2, "real")]));
    assert_eq!(
        summary("K4"),
        owned(&[("K4:[0,0]", 1, "real"), ("K4:[0,1]", 1, "real"), ("K4:[1,0]", 1, "real"), ("K4:[1,1]", 1, "real")])
    );
    assert_eq!(
        summary("C3xC4"),
        owned(&[
            ("C3xC4:[0,0]", 1, "real"),
            ("C3xC4:[0,1]", 2, "complex"),
            ("C3xC4:[0,2]", 1, "real"),
            ("C3xC4:[1,0]", 2, "complex"),
            ("C3xC4:[1,1]", 2, "complex"),
            ("C3xC4:[1,-1]", 2, "complex"),
            ("C3xC4:[1,2]", 2, "complex"),
        ])
    );
    let k4c2 = summary("K4xC2");
    assert_eq!(k4c2.len(), 8);
    assert_eq!(k4c2[5], ("K4xC2:[1,0,1]".to_string(), 1, "real"));
}

#[test]
fn product_irreps_have_the_expected_characters() {
    // K4xC2:[a,b,c] is (-1)^a, (-1)^b, (-1)^c on the three generators
    let g = Group::parse("K4xC2").unwrap();
    for irrep in g.irreps().unwrap() {
        let label = irrep.id().trim_start_matches("K4xC2:[").trim_end_matches(']');
        let bits: Vec<f64> = label.split(',').map(|b| if b == "1" { -1.0 } else { 1.0 }).collect();
        for (&s, &bit) in g.generators().iter().zip(&bits) {
            assert_eq!(irrep.characters()[s], bit, "{}", irrep.id());
        }
    }
    // C3xC4:[a,b] has character 2 cos(2 pi (a i / 3 + b j / 4)) at (r^i, t^j)
    let g = Group::parse("C3xC4").unwrap();
    for irrep in g.irreps().unwrap().iter().filter(|k| k.dim() == 2) {
        let label = irrep.id().trim_start_matches("C3xC4:[").trim_end_matches(']');
        let ab: Vec<f64> = label.split(',').map(|x| x.parse().unwrap()).collect();
        for e in g.elements() {
            let (i, j) = ((e / 4) as f64, (e % 4) as f64);
            let expected = 2.0 * (2.0 * std::f64::consts::PI * (ab[0] * i / 3.0 + ab[1] * j / 4.0)).cos();
            assert!((irrep.characters()[e] - expected).abs() < 1e-12, "{} at {e}", irrep.id());
        }
    }
}

#[test]
fn small_dihedral_groups_are_the_small_abelian_groups() {
    // D1 = C2 and D2 = K4 with identical Cayley tables under the documented indexing
    // (D2: e, r, s, rs; K4: e, t, s, st), hence identical sets of characters.
    for (dihedral, abelian) in [("D1", "C2"), ("D2", "K4")] {
        let (d, a) = (Group::parse(dihedral).unwrap(), Group::parse(abelian).unwrap());
        for x in d.elements() {
            for y in d.elements() {
                assert_eq!(d.compose(x, y), a.compose(x, y), "{dihedral} vs {abelian}");
            }
        }
        let rows = |g: &Group| {
            let mut rows: Vec<Vec<i64>> =
                g.irreps().unwrap().iter().map(|k| k.characters().iter().map(|c| c.round() as i64).collect()).collect();
            rows.sort();
            rows
        };
        assert_eq!(rows(&d), rows(&a));
    }
}
