//! What a run was: its task, the seed of its scenario and free labels (`stack=humble`,
//! `controller=rpp-v2`). The robot's stack says so in a run event
//! (`{"event": "start", "task": "office02/1", "seed": 7, "labels": {...}}`), the agent adds the
//! labels it was started with (`--label KEY=VALUE`), and reports carry them. Everything here
//! comes from the network: sizes are bounded and a value out of bounds is an error, never
//! truncated silently.

use std::collections::BTreeMap;

/// Most labels on one run (the agent's and the run event's together).
pub const MAX_LABELS: usize = 16;
/// Longest label key, bytes.
pub const MAX_LABEL_KEY: usize = 64;
/// Longest label value, bytes.
pub const MAX_LABEL_VALUE: usize = 256;
/// Longest task name, bytes.
pub const MAX_TASK: usize = 256;
/// Longest run event payload the agent decodes, bytes.
pub const MAX_RUN_EVENT: usize = 16 * 1024;

/// Why a task or a label was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LabelError {
    #[error("more than {MAX_LABELS} labels ({0})")]
    TooMany(usize),
    #[error("label key of {0} bytes (at most {MAX_LABEL_KEY})")]
    KeyTooLong(usize),
    #[error(
        "label key {0:?} is not made of ASCII letters, digits, `_`, `-` and `.` (or is empty)"
    )]
    BadKey(String),
    #[error("label value of {0} bytes (at most {MAX_LABEL_VALUE})")]
    ValueTooLong(usize),
    #[error("task name of {0} bytes (at most {MAX_TASK})")]
    TaskTooLong(usize),
    #[error("a task name or label value holds a control character")]
    ControlCharacter,
    #[error("`{0}` is not KEY=VALUE")]
    NotKeyValue(String),
}

/// Checks a label key: 1 to [`MAX_LABEL_KEY`] bytes of ASCII letters, digits, `_`, `-`, `.`
/// (it names a query parameter, `label.<key>`, and a CSV column).
pub fn check_label_key(key: &str) -> Result<(), LabelError> {
    if key.len() > MAX_LABEL_KEY {
        return Err(LabelError::KeyTooLong(key.len()));
    }
    if key.is_empty()
        || !key
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'))
    {
        return Err(LabelError::BadKey(key.to_owned()));
    }
    Ok(())
}

fn check_text(text: &str) -> Result<(), LabelError> {
    if text.chars().any(char::is_control) {
        return Err(LabelError::ControlCharacter);
    }
    Ok(())
}

/// Checks a label value: at most [`MAX_LABEL_VALUE`] bytes, no control character.
pub fn check_label_value(value: &str) -> Result<(), LabelError> {
    if value.len() > MAX_LABEL_VALUE {
        return Err(LabelError::ValueTooLong(value.len()));
    }
    check_text(value)
}

/// Checks a set of labels: at most [`MAX_LABELS`], each key and value checked.
pub fn check_labels(labels: &BTreeMap<String, String>) -> Result<(), LabelError> {
    if labels.len() > MAX_LABELS {
        return Err(LabelError::TooMany(labels.len()));
    }
    for (k, v) in labels {
        check_label_key(k)?;
        check_label_value(v)?;
    }
    Ok(())
}

/// Checks a task name: at most [`MAX_TASK`] bytes, no control character.
pub fn check_task(task: &str) -> Result<(), LabelError> {
    if task.len() > MAX_TASK {
        return Err(LabelError::TaskTooLong(task.len()));
    }
    check_text(task)
}

/// Parses `KEY=VALUE` (the agent's `--label`), checked.
pub fn parse_label(text: &str) -> Result<(String, String), LabelError> {
    let (k, v) = text
        .split_once('=')
        .ok_or_else(|| LabelError::NotKeyValue(text.to_owned()))?;
    check_label_key(k)?;
    check_label_value(v)?;
    Ok((k.to_owned(), v.to_owned()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_and_characters_are_checked() {
        assert_eq!(
            parse_label("stack=humble"),
            Ok(("stack".into(), "humble".into()))
        );
        assert_eq!(parse_label("v=a=b"), Ok(("v".into(), "a=b".into())));
        assert_eq!(parse_label("v="), Ok(("v".into(), String::new())));
        assert!(matches!(
            parse_label("novalue"),
            Err(LabelError::NotKeyValue(_))
        ));
        assert!(matches!(parse_label("=x"), Err(LabelError::BadKey(_))));
        assert!(matches!(parse_label("a b=x"), Err(LabelError::BadKey(_))));
        assert!(matches!(parse_label("a;b=x"), Err(LabelError::BadKey(_))));
        let long_key = "k".repeat(MAX_LABEL_KEY + 1);
        assert_eq!(
            check_label_key(&long_key),
            Err(LabelError::KeyTooLong(MAX_LABEL_KEY + 1))
        );
        assert!(check_label_key(&"k".repeat(MAX_LABEL_KEY)).is_ok());
        assert_eq!(
            check_label_value(&"v".repeat(MAX_LABEL_VALUE + 1)),
            Err(LabelError::ValueTooLong(MAX_LABEL_VALUE + 1))
        );
        assert_eq!(check_label_value("a\nb"), Err(LabelError::ControlCharacter));
        assert!(check_task(&"t".repeat(MAX_TASK)).is_ok());
        assert_eq!(
            check_task(&"t".repeat(MAX_TASK + 1)),
            Err(LabelError::TaskTooLong(MAX_TASK + 1))
        );
        let many: BTreeMap<String, String> = (0..=MAX_LABELS)
            .map(|i| (format!("k{i}"), "v".to_owned()))
            .collect();
        assert_eq!(
            check_labels(&many),
            Err(LabelError::TooMany(MAX_LABELS + 1))
        );
        let mut ok = many;
        ok.pop_first();
        assert!(check_labels(&ok).is_ok());
    }
}
