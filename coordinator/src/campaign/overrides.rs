//! Overrides of scenario fields by path, applied to the scenario's TOML
//! value tree before it is validated (so an override is checked exactly like
//! the same value written in the scenario).
//!
//! Path syntax: keys separated by `.`. A number selects an array element:
//! under `bodies` it is the body **id** (bodies are numbered 1..n in file
//! order, so `bodies.3` is the third `[[bodies]]`); in every other array
//! (`edges`, `leader`, `position`, `law.v_d`, …) it is the 0-based index
//! in file order (`edges.0` is the first `[[edges]]`). Missing tables on
//! the way are created (`bodies.2.gains.k_c` on a body without gains).

use toml::Value;

/// Set `path` to `value` in `root`; the error is the reason (the caller names file and field).
pub fn set(root: &mut Value, path: &str, value: Value) -> Result<(), String> {
    let parts: Vec<&str> = path.split('.').collect();
    if parts.iter().any(|p| p.trim().is_empty()) {
        return Err("empty path segment (use `a.b.c`)".into());
    }
    let mut cur = root;
    for (n, part) in parts.iter().enumerate() {
        let last = n + 1 == parts.len();
        let parent = parts[..n].join(".");
        let here = if parent.is_empty() {
            "the scenario".to_string()
        } else {
            format!("`{parent}`")
        };
        cur = match cur {
            Value::Table(t) => {
                if last {
                    t.insert(part.to_string(), value);
                    return Ok(());
                }
                t.entry(part.to_string())
                    .or_insert_with(|| Value::Table(toml::Table::new()))
            }
            Value::Array(a) => {
                let k: usize = part
                    .parse()
                    .map_err(|_| format!("{here} is an array: `{part}` must be a number"))?;
                let idx = if parent.ends_with("bodies") && !parent.contains('.') {
                    body_index(a, k)?
                } else if k < a.len() {
                    k
                } else {
                    return Err(format!(
                        "{here} has {} elements (0-based indices 0..{}): no index {k}",
                        a.len(),
                        a.len().saturating_sub(1)
                    ));
                };
                if last {
                    a[idx] = value;
                    return Ok(());
                }
                &mut a[idx]
            }
            other => {
                return Err(format!(
                    "{here} is a {}, not a table or array: cannot select `{part}`",
                    other.type_str()
                ))
            }
        };
    }
    unreachable!("the loop returns at the last segment")
}

/// Index of the body with id `id` (bodies are numbered 1..n in file order).
fn body_index(bodies: &[Value], id: usize) -> Result<usize, String> {
    bodies
        .iter()
        .position(|b| b.get("id").and_then(Value::as_integer) == Some(id as i64))
        .ok_or_else(|| {
            format!(
                "no body with id {id} (bodies are numbered 1..{} in file order)",
                bodies.len()
            )
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario() -> Value {
        toml::from_str(
            "name = \"x\"\n[[bodies]]\nid = 1\nposition = [0.0, 0.0, 0.0]\n\
             [[bodies]]\nid = 2\nposition = [1.0, 0.0, 0.0]\n\
             [[edges]]\nobserver = 2\ntarget = 1\n",
        )
        .unwrap()
    }

    #[test]
    fn bodies_are_selected_by_id_and_arrays_by_index() {
        let mut v = scenario();
        set(&mut v, "bodies.2.gains.k_c", Value::Float(20.0)).unwrap();
        set(&mut v, "bodies.1.position.2", Value::Float(5.0)).unwrap();
        set(&mut v, "edges.0.d", Value::Array(vec![Value::Float(1.0)])).unwrap();
        assert_eq!(v["bodies"][1]["gains"]["k_c"].as_float(), Some(20.0));
        assert_eq!(v["bodies"][0]["position"][2].as_float(), Some(5.0));
        assert!(v["edges"][0]["d"].is_array());
    }

    #[test]
    fn bad_paths_say_why() {
        let mut v = scenario();
        assert!(set(&mut v, "bodies.3.gains.k_c", Value::Float(1.0))
            .unwrap_err()
            .contains("no body with id 3"));
        assert!(set(&mut v, "edges.4.d", Value::Float(1.0))
            .unwrap_err()
            .contains("no index 4"));
        assert!(set(&mut v, "name.x", Value::Float(1.0))
            .unwrap_err()
            .contains("is a string"));
        assert!(set(&mut v, "bodies.x", Value::Float(1.0))
            .unwrap_err()
            .contains("must be a number"));
        assert!(set(&mut v, "a..b", Value::Float(1.0)).is_err());
    }
}
