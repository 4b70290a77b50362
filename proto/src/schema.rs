//! JSON Schemas of the messages, generated from the types themselves so that they cannot
//! drift apart. The archive carries them (MCAP schema encoding `jsonschema`).

use schemars::JsonSchema;

/// The JSON Schema of `T`, as a JSON value.
pub fn schema_of<T: JsonSchema>() -> serde_json::Value {
    serde_json::to_value(schemars::schema_for!(T)).unwrap_or(serde_json::Value::Null)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::Metrics;

    #[test]
    fn metrics_schema_names_the_six_metrics_and_allows_null() {
        let schema = schema_of::<Metrics>();
        let props = schema["properties"].as_object().expect("properties");
        assert_eq!(props.len(), 6);
        let tt = serde_json::to_string(&props["travel_time"]).unwrap();
        assert!(tt.contains("null"), "{tt}");
    }
}
