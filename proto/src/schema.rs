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

    #[test]
    fn report_and_run_event_schemas_name_the_task_labels_and_extra_metrics() {
        use crate::report::{RunEvent, RunReport};
        let report = schema_of::<RunReport>();
        let props = report["properties"].as_object().expect("properties");
        for field in [
            "task",
            "seed",
            "labels",
            "extra_metrics",
            "reference_length",
            "robot_radius",
            "reference_speed",
        ] {
            assert!(props.contains_key(field), "{field}");
        }
        // Older reports without them still validate: none of them is required.
        let required: Vec<&str> = report["required"]
            .as_array()
            .map(|r| r.iter().filter_map(|v| v.as_str()).collect())
            .unwrap_or_default();
        for field in ["task", "seed", "labels", "extra_metrics"] {
            assert!(!required.contains(&field), "{field} is required");
        }
        let text = serde_json::to_string(&report).unwrap();
        for m in crate::metrics::ExtraMetric::ALL {
            assert!(text.contains(m.name()), "{}", m.name());
        }
        let event = schema_of::<RunEvent>();
        let props = event["properties"].as_object().expect("properties");
        assert!(props.contains_key("task") && props.contains_key("labels"));
        // An older report (no task, labels or extra metrics) reads back as task unknown.
        let old = r#"{"robot":"r","planner":"p","run_id":"x","map":null,"start":null,
            "goal":{"x":0,"y":0,"theta":0},"outcome":"reached","reason":"","started_at":0,
            "ended_at":1,"records":0,"rejected_records":0,"rejections":{"non_finite":0,
            "time_not_increasing":0},"d_safe":0.5,"metrics":{"min_obstacle_distance":null,
            "time_in_danger":null,"travel_time":null,"mean_planning_time":null,
            "path_smoothness":null,"velocity_smoothness":null}}"#;
        let r: RunReport = serde_json::from_str(old).unwrap();
        assert_eq!(r.task_or_unknown(), "unknown");
        assert!(r.labels.is_empty() && r.extra_metrics.path_length.is_none());
    }
}
