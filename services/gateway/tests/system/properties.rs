//! Property tests of the settings JSON of `PUT /api/v1/settings`: arbitrary JSON never panics,
//! every rejection names the field it is about, and an accepted change is valid and carries
//! exactly the values asked for.

#![allow(clippy::unwrap_used, clippy::expect_used)] // a failed unwrap is a failed test

use proptest::prelude::*;
use roadprof_gateway::settings::apply_patch;
use roadprof_gateway::testing::default_effective;
use serde_json::{Map, Value, json};

/// Any JSON value, a few levels deep, with keys that sometimes are real ones.
fn any_json() -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        (-1.0e9f64..1.0e9).prop_map(|x| json!(x)),
        any::<i64>().prop_map(|i| json!(i)),
        "[ -~]{0,8}".prop_map(Value::String),
    ];
    let key = prop_oneof![
        prop::sample::select(vec![
            "observer",
            "classifier",
            "active",
            "paper",
            "kalman",
            "spatial",
            "lambda",
            "n_q",
            "smoother_lag_s",
            "road_scale",
            "mode",
            "t_f_s",
            "band_cycles_per_m",
        ])
        .prop_map(str::to_string),
        "[a-z_]{0,8}",
    ];
    leaf.prop_recursive(4, 48, 6, move |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..4).prop_map(Value::Array),
            prop::collection::btree_map(key.clone(), inner, 0..5)
                .prop_map(|m| Value::Object(m.into_iter().collect::<Map<_, _>>())),
        ]
    })
}

/// Every leaf path of the default settings JSON (`["observer", "paper", "lambda"]`, …).
fn leaf_paths() -> Vec<Vec<String>> {
    fn walk(v: &Value, path: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
        match v {
            Value::Object(m) => {
                for (k, x) in m {
                    path.push(k.clone());
                    walk(x, path, out);
                    path.pop();
                }
            }
            _ => out.push(path.clone()),
        }
    }
    let tree = serde_json::to_value(default_effective().settings).unwrap();
    let mut out = Vec::new();
    walk(&tree, &mut Vec::new(), &mut out);
    out
}

fn insert(tree: &mut Value, path: &[String], value: Value) {
    let mut node = tree;
    for key in &path[..path.len() - 1] {
        node = node
            .as_object_mut()
            .unwrap()
            .entry(key.clone())
            .or_insert_with(|| json!({}));
    }
    node.as_object_mut()
        .unwrap()
        .insert(path[path.len() - 1].clone(), value);
}

/// A change of 1–4 real leaves to values of any type and size.
fn real_patch() -> impl Strategy<Value = Vec<(Vec<String>, Value)>> {
    let paths = leaf_paths();
    let value = prop_oneof![
        4 => (-10.0f64..10.0).prop_map(|x| json!(x)),
        2 => (0u32..100).prop_map(|i| json!(i)),
        1 => (-1.0e12f64..1.0e12).prop_map(|x| json!(x)),
        1 => any::<bool>().prop_map(Value::Bool),
        1 => Just(Value::Null),
        1 => Just(json!("fast")),
        1 => Just(json!([0.3, 2.0])),
    ];
    prop::collection::vec((prop::sample::select(paths), value), 1..5)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_json_never_panics_and_errors_name_a_field_of_the_change(patch in any_json()) {
        let current = default_effective();
        match apply_patch(&current, &patch) {
            Ok(settings) => prop_assert!(settings.validate().is_ok()),
            Err(errors) => {
                prop_assert!(!errors.is_empty());
                let top: Vec<String> = patch
                    .as_object()
                    .map(|m| m.keys().cloned().collect())
                    .unwrap_or_default();
                for e in &errors {
                    prop_assert!(!e.message.is_empty());
                    let head = e.field.split('.').next().unwrap_or("");
                    prop_assert!(
                        e.field.is_empty() || top.iter().any(|k| k == head),
                        "{e:?} names no key of {patch}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_change_of_real_fields_is_applied_exactly_or_refused_by_field(changes in real_patch()) {
        let current = default_effective();
        let mut patch = json!({});
        for (path, value) in &changes {
            insert(&mut patch, path, value.clone());
        }
        // The last value given for a path is the one in the patch.
        let asked: Vec<(String, Value)> = changes
            .iter()
            .map(|(p, _)| {
                let v = p.iter().try_fold(&patch, |n, k| n.get(k)).unwrap().clone();
                (p.join("."), v)
            })
            .collect();
        match apply_patch(&current, &patch) {
            Ok(settings) => {
                prop_assert!(settings.validate().is_ok());
                let tree = serde_json::to_value(&settings).unwrap();
                for (path, want) in &asked {
                    let got = path.split('.').try_fold(&tree, |n, k| n.get(k)).unwrap();
                    match (got.as_f64(), want.as_f64()) {
                        (Some(g), Some(w)) => prop_assert_eq!(g, w, "{}", path),
                        _ => prop_assert_eq!(got, want, "{}", path),
                    }
                }
            }
            Err(errors) => {
                for e in &errors {
                    prop_assert!(
                        e.field.is_empty() || asked.iter().any(|(p, _)| *p == e.field),
                        "{e:?} is not one of the fields changed: {patch}"
                    );
                }
            }
        }
    }
}
