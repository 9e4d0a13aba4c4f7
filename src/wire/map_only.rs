//! Object-only deserialization for the wire's struct types.
//!
//! serde's derived `Deserialize` for a struct also accepts a JSON array of its fields in
//! declaration order (`"weights": [1, 2]`, even `[null, null]`), which the contract and
//! the OpenAPI document do not allow: a struct is a JSON object. [`map_only!`] keeps the
//! derived field handling (defaults, renames, error paths) and only refuses the array
//! form: the type derives with `#[serde(remote = "Self")]`, which turns the derived code
//! into inherent `serialize` / `deserialize` functions, and the macro implements the
//! traits around them, deserializing through `deserialize_map`.
//!
//! ```ignore
//! #[derive(Serialize, Deserialize)]
//! #[serde(remote = "Self")]
//! pub struct Point { pub x: f64, pub y: f64 }
//! crate::wire::map_only!(Point, "a Point object");
//! ```

/// Implements `Serialize` and object-only `Deserialize` for a type that derives both
/// with `#[serde(remote = "Self")]` (see the module doc). A non-object value fails with
/// serde's "invalid type: …, expected {expecting}" error.
#[macro_export]
#[doc(hidden)]
macro_rules! __wire_map_only {
    ($ty:ty, $expecting:literal) => {
        impl<'de> ::serde::Deserialize<'de> for $ty {
            fn deserialize<D: ::serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                struct MapOnly;
                impl<'de> ::serde::de::Visitor<'de> for MapOnly {
                    type Value = $ty;
                    fn expecting(&self, f: &mut ::std::fmt::Formatter<'_>) -> ::std::fmt::Result {
                        f.write_str($expecting)
                    }
                    fn visit_map<A: ::serde::de::MapAccess<'de>>(
                        self,
                        map: A,
                    ) -> Result<$ty, A::Error> {
                        <$ty>::deserialize(::serde::de::value::MapAccessDeserializer::new(map))
                    }
                }
                d.deserialize_map(MapOnly)
            }
        }

        impl ::serde::Serialize for $ty {
            fn serialize<S: ::serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                <$ty>::serialize(self, s)
            }
        }
    };
}

pub use crate::__wire_map_only as map_only;

#[cfg(test)]
mod tests {
    use crate::model::{Limits, State};
    use crate::wire::{Point, WeightsMsg};

    #[test]
    fn objects_parse_and_arrays_are_refused() {
        let w: WeightsMsg = serde_json::from_str(r#"{"wt": 2}"#).unwrap();
        assert_eq!(w.wt, Some(2.0));
        for bad in ["[null, null]", "[1, 2, 3, 4]", "[]", "3", "\"wt\""] {
            let e = serde_json::from_str::<WeightsMsg>(bad).unwrap_err();
            assert!(
                e.to_string().contains("expected a Weights object"),
                "{bad}: {e}"
            );
        }
        assert!(serde_json::from_str::<State>("[0, 0, 0]").is_err());
        assert!(serde_json::from_str::<Limits>("[1, 1]").is_err());
        assert!(serde_json::from_str::<Point>("[1, 1]").is_err());
        let s: State = serde_json::from_str(r#"{"x": 1, "y": 2, "theta": 0}"#).unwrap();
        assert_eq!((s.x, s.y, s.v), (1.0, 2.0, 0.0));
        // Serialization is the derived one.
        assert_eq!(
            serde_json::to_string(&Point { x: 1.0, y: 2.0 }).unwrap(),
            r#"{"x":1.0,"y":2.0}"#
        );
    }

    #[test]
    fn error_paths_still_name_the_field() {
        let e = crate::wire::parse_json::<crate::wire::PlanRequest>(
            br#"{"pursuer":{"x":0,"y":0,"theta":0},"limits":{"v_max":1,"omega_max":1},
                "planner":"lm","weights":[null,null]}"#,
        )
        .unwrap_err();
        assert_eq!((e.status, e.field.as_deref()), (422, Some("weights")));
        let e = crate::wire::parse_json::<crate::wire::PlanRequest>(
            br#"{"pursuer":{"x":0,"y":0,"theta":"a"},"limits":{"v_max":1,"omega_max":1},"planner":"x"}"#,
        )
        .unwrap_err();
        assert_eq!(e.field.as_deref(), Some("pursuer.theta"));
    }
}
