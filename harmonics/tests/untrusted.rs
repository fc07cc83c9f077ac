//! The parsers of outside text in `dha-harmonics` (group names, robot descriptions) return a
//! value or an error on any input, never panic, and bound what they build: random names,
//! and text and value mutations of the mini-cheetah's description. 256 cases each.

use dha_harmonics::{Group, HarmonicsError, MAX_ENTRIES, MAX_ORDER, Robot};
use proptest::prelude::*;
use proptest::test_runner::Config;
use serde_json::Value;

/// 256 cases a test (seconds in CI); `PROPTEST_CASES=N` runs more for a deeper search.
fn config() -> Config {
    let cases = if std::env::var_os("PROPTEST_CASES").is_some() { Config::default().cases } else { 256 };
    Config { cases, failure_persistence: None, ..Config::default() }
}

const MINI_CHEETAH: &str = include_str!("../robots/mini_cheetah.json");

/// A robot that loads is consistent: every subgroup's representation acts on the whole state.
fn check_robot(text: &str) {
    match Robot::from_json(text) {
        Ok(robot) => {
            for s in robot.subgroups() {
                let rep = s.representation();
                assert_eq!(rep.dim(), robot.state_dim());
                assert!(rep.group().order() * rep.dim() * rep.dim() <= MAX_ENTRIES);
            }
        }
        Err(e) => assert!(!e.to_string().is_empty()),
    }
}

fn value_mutation(doc: &Value, at: usize, value: Value) -> Value {
    fn slots(doc: &Value, at: String, out: &mut Vec<String>) {
        match doc {
            Value::Object(m) => m.iter().for_each(|(k, v)| slots(v, format!("{at}/{k}"), out)),
            Value::Array(a) => a.iter().enumerate().for_each(|(i, v)| slots(v, format!("{at}/{i}"), out)),
            _ => {}
        }
        out.push(at);
    }
    let mut doc = doc.clone();
    let mut all = Vec::new();
    slots(&doc, String::new(), &mut all);
    if let Some(slot) = doc.pointer_mut(&all[at % all.len()]) {
        *slot = value;
    }
    doc
}

fn json_value() -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        prop::sample::select(vec![0i64, 1, -1, -128, 127, 128, 255, 45, 46, 100_000, i64::MAX]).prop_map(Value::from),
        any::<f64>().prop_map(Value::from),
        prop::sample::select(vec!["sagittal", "frontal", "K4", "C2", "C3", "D1024", "K4_x", "joint_pos", ""]).prop_map(Value::from),
    ];
    leaf.prop_recursive(2, 24, 5, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..5).prop_map(Value::Array),
            prop::collection::btree_map(prop::sample::select(vec!["perm", "sign", "dim", "actions", "x"]).prop_map(str::to_owned), inner, 0..3)
                .prop_map(|m| Value::Object(m.into_iter().collect())),
        ]
    })
}

/// A signed permutation whose sign is -128 (no absolute value in i8) is refused, not a panic;
/// a state too large for dense actions is refused before they are made.
#[test]
fn regressions() {
    let doc: Value = serde_json::from_str(MINI_CHEETAH).unwrap();
    let mut bad = doc.clone();
    let sign = bad.pointer_mut("/observables/base_z/actions/sagittal/sign").expect("the mini-cheetah's base_z");
    *sign = serde_json::json!([-128]);
    let e = Robot::from_json(&bad.to_string()).unwrap_err().to_string();
    assert!(e.contains("sign entry -128 is not 1 or -1"), "{e}");
    let n = 5000;
    let perm: Vec<usize> = (0..n).collect();
    let big = serde_json::json!({
        "generators": ["a"],
        "state_layout": ["x"],
        "observables": {"x": {"dim": n, "actions": {"a": {"perm": perm, "sign": vec![1; n]}}}},
        "subgroups": {"C1": []},
    });
    let Err(e) = Robot::from_json(&big.to_string()) else { panic!("a state of dimension {n} accepted") };
    assert!(matches!(e, HarmonicsError::TooLarge { limit: MAX_ENTRIES, .. }), "{e}");
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn group_names_never_panic(name in prop_oneof!["[CDKx0-9]{0,12}", ".{0,12}"]) {
        if let Ok(g) = Group::parse(&name) {
            prop_assert!(g.order() >= 1 && g.order() <= MAX_ORDER);
            prop_assert_eq!(g.element_words().map(|w| w.len()), Some(g.order()));
        }
    }

    #[test]
    fn robot_text_mutations_never_panic(edits in prop::collection::vec((any::<usize>(), any::<char>(), 0u8..3), 1..5)) {
        let mut c: Vec<char> = MINI_CHEETAH.chars().collect();
        for (i, ch, kind) in edits {
            let n = c.len().max(1);
            match kind {
                0 => c[i % n] = ch,
                1 => c.insert(i % (c.len() + 1), ch),
                _ => {
                    c.remove(i % n);
                }
            }
        }
        check_robot(&c.into_iter().collect::<String>());
    }

    #[test]
    fn robot_value_mutations_never_panic(at in any::<usize>(), value in json_value()) {
        let doc: Value = serde_json::from_str(MINI_CHEETAH).unwrap();
        check_robot(&value_mutation(&doc, at, value).to_string());
    }
}
