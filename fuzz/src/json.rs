//! Mutations of a valid JSON document: a value anywhere in it replaced by a hostile one, a key
//! removed, an array entry repeated; then possibly a text-level cut or splice.

use proptest::prelude::*;
use serde_json::{Value, json};

/// One change at the node that `path` picks (each index taken modulo the children there).
#[derive(Debug, Clone)]
enum Change {
    Replace(Value),
    Remove,
    Repeat(usize),
}

/// JSON values that break readers: wrong types, signs, extremes, traversal paths, long text,
/// deep nesting.
fn hostile_value() -> impl Strategy<Value = Value> {
    let fixed = prop::sample::select(vec![
        Value::Null,
        json!(true),
        json!(-1),
        json!(0),
        json!(-0.0),
        json!(0.5),
        json!(1e308),
        json!(-1e308),
        json!(u64::MAX),
        json!(i64::MIN),
        json!(""),
        json!("x"),
        json!("../../../etc/passwd"),
        json!("/etc/passwd"),
        json!([]),
        json!({}),
        json!([0.5]),
        json!([0.5, 0.5, 0.5]),
    ]);
    prop_oneof![
        6 => fixed,
        1 => any::<f64>().prop_filter_map("JSON numbers are finite", |v| serde_json::Number::from_f64(v).map(Value::Number)),
        1 => any::<i64>().prop_map(Value::from),
        1 => crate::hostile().prop_map(Value::String),
        1 => (1usize..200).prop_map(|depth| (0..depth).fold(json!(0), |v, _| json!([v]))),
    ]
}

fn change() -> impl Strategy<Value = (Vec<usize>, Change)> {
    let path = prop::collection::vec(any::<usize>(), 0..6);
    let change = prop_oneof![
        4 => hostile_value().prop_map(Change::Replace),
        2 => Just(Change::Remove),
        1 => (1usize..2000).prop_map(Change::Repeat),
    ];
    (path, change)
}

/// `valid` serialised after one to four value-level changes, then with one chance in four a
/// text-level [`crate::Edit`] (fields split at `,`).
pub fn mutated_json(valid: Value) -> impl Strategy<Value = String> {
    let text_edits = prop::collection::vec(crate::edit::edit(), 0..2);
    (prop::collection::vec(change(), 1..5), text_edits, 0u8..4).prop_map(
        move |(changes, edits, p)| {
            let mut v = valid.clone();
            for (path, c) in &changes {
                apply(&mut v, path, c);
            }
            let text = v.to_string();
            if p == 0 {
                crate::apply(&text, ',', &edits)
            } else {
                text
            }
        },
    )
}

/// Walk `path` down from `root` and change the node reached (the root itself is only ever
/// replaced).
fn apply(root: &mut Value, path: &[usize], change: &Change) {
    let mut node = root;
    for (depth, &i) in path.iter().enumerate() {
        let last = depth + 1 == path.len();
        let (len, is_leaf_parent) = match &*node {
            Value::Array(a) => (a.len(), last),
            Value::Object(o) => (o.len(), last),
            _ => break,
        };
        if len == 0 {
            break;
        }
        if is_leaf_parent {
            change_child(node, i % len, change);
            return;
        }
        node = match node {
            Value::Array(a) => &mut a[i % len],
            Value::Object(o) => o.values_mut().nth(i % len).expect("index below len"),
            _ => unreachable!("matched above"),
        };
    }
    if let Change::Replace(v) = change {
        *node = v.clone();
    }
}

fn change_child(parent: &mut Value, i: usize, change: &Change) {
    match (parent, change) {
        (Value::Array(a), Change::Replace(v)) => a[i] = v.clone(),
        (Value::Array(a), Change::Remove) => {
            a.remove(i);
        }
        (Value::Array(a), Change::Repeat(n)) => {
            let item = a[i].clone();
            a.splice(i..i, std::iter::repeat_n(item, *n));
        }
        (Value::Object(o), Change::Replace(v)) => {
            let key = o.keys().nth(i).expect("index below len").clone();
            o.insert(key, v.clone());
        }
        (Value::Object(o), Change::Remove) => {
            let key = o.keys().nth(i).expect("index below len").clone();
            o.remove(&key);
        }
        (Value::Object(_), Change::Repeat(_)) | (_, _) => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_change_lands_on_the_node_its_path_picks() {
        let mut v = json!({"a": [1, 2, 3], "b": {"c": 4}});
        apply(&mut v, &[0, 1], &Change::Replace(json!(-1)));
        assert_eq!(v, json!({"a": [1, -1, 3], "b": {"c": 4}}));
        apply(&mut v, &[1, 0], &Change::Remove);
        assert_eq!(v, json!({"a": [1, -1, 3], "b": {}}));
        apply(&mut v, &[0, 2], &Change::Repeat(2));
        assert_eq!(v, json!({"a": [1, -1, 3, 3, 3], "b": {}}));
        apply(&mut v, &[], &Change::Replace(json!(null)));
        assert_eq!(v, Value::Null);
    }
}
