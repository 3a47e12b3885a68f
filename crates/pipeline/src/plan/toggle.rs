//! An optional setting in a plan file: `false` turns it off, `true` takes its default, a
//! table (or value) sets it. TOML has no `null`, so `None` is written as `false`.

use serde::de::{DeserializeOwned, Error};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

pub fn serialize<S: Serializer, T: Serialize>(v: &Option<T>, s: S) -> Result<S::Ok, S::Error> {
    match v {
        Some(x) => x.serialize(s),
        None => s.serialize_bool(false),
    }
}

pub fn deserialize<'de, D, T>(d: D) -> Result<Option<T>, D::Error>
where
    D: Deserializer<'de>,
    T: DeserializeOwned + Default,
{
    // Read as a generic value first, so that `false` / `true` are told apart from the
    // setting, and the setting's own errors (an unknown field) are kept.
    match serde_json::Value::deserialize(d)? {
        serde_json::Value::Bool(false) => Ok(None),
        serde_json::Value::Bool(true) => Ok(Some(T::default())),
        v => serde_json::from_value(v)
            .map(Some)
            .map_err(D::Error::custom),
    }
}

#[cfg(test)]
mod tests {
    use serde::{Deserialize, Serialize};

    #[derive(Debug, PartialEq, Serialize, Deserialize, Default)]
    #[serde(default, deny_unknown_fields)]
    struct Inner {
        a: u32,
    }

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct Outer {
        #[serde(with = "super")]
        x: Option<Inner>,
    }

    #[test]
    fn false_true_and_a_table_round_trip_through_toml() {
        let off: Outer = toml::from_str("x = false").unwrap();
        assert_eq!(off.x, None);
        let on: Outer = toml::from_str("x = true").unwrap();
        assert_eq!(on.x, Some(Inner { a: 0 }));
        let set: Outer = toml::from_str("[x]\na = 7").unwrap();
        assert_eq!(set.x, Some(Inner { a: 7 }));
        for v in [off, set] {
            let back: Outer = toml::from_str(&toml::to_string(&v).unwrap()).unwrap();
            assert_eq!(back, v);
        }
        let bad = toml::from_str::<Outer>("[x]\nb = 1")
            .unwrap_err()
            .to_string();
        assert!(bad.contains("unknown field `b`"), "{bad}");
    }
}
