//! Robot symmetry descriptions: the built-in mini-cheetah and user-supplied JSON.

use dha_harmonics::{BUILTIN_ROBOTS, HarmonicsError, IsotypicDecomposition, Representation, Robot};
use nalgebra::DMatrix;

#[test]
fn mini_cheetah_layout() {
    let robot = Robot::builtin("mini_cheetah").unwrap();
    assert_eq!(robot.state_dim(), 46);
    assert_eq!(robot.generators(), ["sagittal", "transversal", "frontal"]);
    let slices: Vec<(&str, std::ops::Range<usize>)> =
        robot.observables().iter().map(|o| (o.name(), o.range())).collect();
    assert_eq!(
        slices,
        [
            ("joint_pos", 0..24),
            ("joint_vel", 24..36),
            ("base_z", 36..37),
            ("base_vel", 37..40),
            ("base_ori", 40..43),
            ("base_ang_vel", 43..46)
        ]
    );
    assert_eq!(robot.observable("joint_vel").unwrap().dim(), 12);
    assert!(matches!(robot.observable("feet_pos"), Err(HarmonicsError::UnknownObservable(_))));
    let labels: Vec<&str> = robot.subgroups().iter().map(|s| s.label()).collect();
    assert_eq!(labels, ["C2", "K4", "K4_sagittal_transversal", "K4xC2"]);
    assert_eq!(BUILTIN_ROBOTS, ["mini_cheetah"]);
}

#[test]
fn mini_cheetah_subgroups_are_the_named_groups() {
    let robot = Robot::builtin("mini_cheetah").unwrap();
    for (label, group, order, generators) in [
        ("K4xC2", "K4xC2", 8, vec![0, 1, 2]),
        ("K4", "K4", 4, vec![1, 2]),
        ("C2", "C2", 2, vec![0]),
        ("K4_sagittal_transversal", "K4", 4, vec![0, 1]),
    ] {
        let sub = robot.subgroup(label).unwrap();
        assert_eq!(sub.group().name(), group);
        assert_eq!(sub.group().order(), order);
        assert_eq!(sub.generators(), generators.as_slice());
        let rep = sub.representation();
        // rho(group generator i) is the state action of the i-th listed robot generator
        for (&s, &robot_generator) in sub.group().generators().iter().zip(sub.generators()) {
            let mut expected = DMatrix::zeros(46, 46);
            for o in robot.observables() {
                let r = o.range();
                expected
                    .view_mut((r.start, r.start), (r.len(), r.len()))
                    .copy_from(&o.actions()[robot_generator].matrix());
            }
            assert_eq!(rep.matrix(s), &expected, "{label}");
        }
        // signed permutation matrices throughout
        for m in rep.matrices() {
            assert!(m.iter().all(|&x| x == 0.0 || x == 1.0 || x == -1.0));
            for row in m.row_iter() {
                assert_eq!(row.iter().filter(|&&x| x != 0.0).count(), 1);
            }
        }
    }
    assert!(matches!(robot.subgroup("D4"), Err(HarmonicsError::UnknownSubgroup { .. })));
    let msg = robot.subgroup("D4").unwrap_err().to_string();
    assert!(msg.contains("K4xC2"), "{msg}");
}

#[test]
fn mini_cheetah_multiplicities() {
    let robot = Robot::builtin("mini_cheetah").unwrap();
    let rep = robot.representation("K4xC2").unwrap();
    let dec = IsotypicDecomposition::new(rep).unwrap();
    let m = dec.multiplicities().to_vec();
    let ids: Vec<&str> = dec.irreps().iter().map(|k| k.id()).collect();
    eprintln!("{:?}", ids.iter().zip(&m).collect::<Vec<_>>());
    // The multiset matches the reference implementation's decomposition (metadata.json,
    // `_obs_rep_irreps`, labelled differently there).
    let mut sorted = m.clone();
    sorted.sort_unstable();
    assert_eq!(sorted, [4, 4, 5, 5, 6, 7, 7, 8]);
    assert_eq!(m.iter().sum::<usize>(), 46);
    // the invariant subspace: base_z plus the invariant joint-position combinations
    assert_eq!(dec.invariant_basis().ncols(), m[0]);
    for label in ["K4", "C2"] {
        let m = robot.representation(label).unwrap().multiplicities().unwrap();
        eprintln!("{label}: {m:?}");
        assert_eq!(m.iter().sum::<usize>(), 46);
    }
}

#[test]
fn observable_representations_are_the_diagonal_blocks() {
    let robot = Robot::builtin("mini_cheetah").unwrap();
    let parts: Vec<Representation> =
        robot.observables().iter().map(|o| robot.observable_representation("K4xC2", o.name()).unwrap()).collect();
    let sum = Representation::direct_sum(&parts).unwrap();
    let state = robot.representation("K4xC2").unwrap();
    assert_eq!(sum.matrices(), state.matrices());
    let base_z = robot.observable_representation("K4", "base_z").unwrap();
    assert_eq!(base_z.multiplicities().unwrap(), [1, 0, 0, 0]);
    // the velocity is a vector: each generator flips one axis
    let vel = robot.observable_representation("K4xC2", "base_vel").unwrap();
    assert!(IsotypicDecomposition::new(&vel).unwrap().max_error() < 1e-15);
    assert!(vel.multiplicities().unwrap().iter().all(|&m| m <= 1));
}

const PENDULUM: &str = r#"{
  "generators": ["mirror"],
  "state_layout": ["q", "dq"],
  "observables": {
    "q": {"dim": 2, "actions": {"mirror": {"perm": [1, 0], "sign": [1, 1]}}},
    "dq": {"dim": 2, "actions": {"mirror": {"perm": [1, 0], "sign": [-1, -1]}}}
  },
  "subgroups": {"C2": ["mirror"], "C1": []}
}"#;

#[test]
fn user_supplied_description() {
    let robot = Robot::from_json(PENDULUM).unwrap();
    assert_eq!(robot.state_dim(), 4);
    let rep = robot.representation("C2").unwrap();
    assert_eq!(rep.multiplicities().unwrap(), [2, 2]);
    assert_eq!(robot.representation("C1").unwrap().multiplicities().unwrap(), [4]);
}

fn edit(from: &str, to: &str) -> String {
    assert!(PENDULUM.contains(from), "{from}");
    PENDULUM.replacen(from, to, 1)
}

#[test]
fn invalid_descriptions_are_errors() {
    let cases = [
        ("{".to_string(), "EOF"),
        ("[]".to_string(), "expected struct RobotFile"),
        (edit(r#""generators": ["mirror"],"#, ""), "missing field `generators`"),
        (edit(r#""perm": [1, 0], "sign": [1, 1]"#, r#""perm": [1, 1], "sign": [1, 1]"#), "repeated"),
        (edit(r#""perm": [1, 0], "sign": [1, 1]"#, r#""perm": [2, 0], "sign": [1, 1]"#), "out of range"),
        (edit(r#""perm": [1, 0], "sign": [1, 1]"#, r#""perm": [1, 0], "sign": [1, 2]"#), "not 1 or -1"),
        (edit(r#""perm": [1, 0], "sign": [1, 1]"#, r#""perm": [1, 0, 2], "sign": [1, 1, 1]"#), "dimension 3"),
        (
            edit(r#""mirror": {"perm": [1, 0], "sign": [1, 1]}"#, r#""flip": {"perm": [1, 0], "sign": [1, 1]}"#),
            "unknown generator \"flip\"",
        ),
        (edit(r#""state_layout": ["q", "dq"]"#, r#""state_layout": ["q"]"#), "not in state_layout"),
        (edit(r#""state_layout": ["q", "dq"]"#, r#""state_layout": ["q", "dq", "dq"]"#), "twice"),
        (edit(r#""state_layout": ["q", "dq"]"#, r#""state_layout": ["q", "dq", "x"]"#), "not an observable"),
        (edit(r#""C2": ["mirror"]"#, r#""C2": ["spin"]"#), "unknown generator \"spin\""),
        (edit(r#""C2": ["mirror"]"#, r#""Q8": ["mirror"]"#), "invalid group name"),
        (edit(r#""C2": ["mirror"]"#, r#""K4": ["mirror"]"#), "generator images"),
        // mirror^3 != identity: the relations of C3 fail
        (edit(r#""C2": ["mirror"]"#, r#""C3": ["mirror"]"#), "not a representation of C3"),
        // mirror^4 = identity, but the image has order 2: not faithful
        (edit(r#""C2": ["mirror"]"#, r#""C4": ["mirror"]"#), "not faithful"),
        (edit(r#""generators": ["mirror"]"#, r#""generators": []"#), "no generators"),
    ];
    for (text, expected) in cases {
        let msg = Robot::from_json(&text).unwrap_err().to_string();
        assert!(msg.contains(expected), "expected {expected:?} in {msg:?}");
        assert!(!msg.contains('\n'), "one line: {msg:?}");
    }
    assert!(matches!(Robot::builtin("atlas"), Err(HarmonicsError::UnknownRobot { .. })));
}
