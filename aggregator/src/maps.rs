//! A folder of maps (`<dir>/<map>/map.yaml` or `<dir>/<map>.yaml`, map_server files as
//! `maps/mrpb/` holds them), looked up by the map names that reports and batches carry. Those
//! names come from the network: only plain names (ASCII letters, digits, `_`, `-`, `.`, not
//! starting with `.`, at most 128 bytes) are looked up, so no name reaches outside the folder.

use std::path::{Path, PathBuf};

use fleet_core::map::{MapError, OccupancyGrid};

/// Whether `name` may be looked up in a maps folder.
pub fn is_plain_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 128
        && !name.starts_with('.')
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'))
}

/// The map_server file of `name` in `dir`, if the name is plain and the file is there.
pub fn find(dir: &Path, name: &str) -> Option<PathBuf> {
    if !is_plain_name(name) {
        return None;
    }
    [
        dir.join(name).join("map.yaml"),
        dir.join(format!("{name}.yaml")),
    ]
    .into_iter()
    .find(|p| p.is_file())
}

/// The grid of `name` in `dir`: `None` if it is not there, an error if it does not load.
pub fn load(dir: &Path, name: &str) -> Option<Result<OccupancyGrid, MapError>> {
    find(dir, name).map(OccupancyGrid::load_yaml)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_plain_names_are_looked_up() {
        for bad in [
            "",
            "..",
            ".hidden",
            "../etc",
            "a/b",
            "a\\b",
            "x\0y",
            "é",
            &"m".repeat(129),
        ] {
            assert!(!is_plain_name(bad), "{bad:?}");
        }
        for good in ["office02", "shopping_mall", "map-1.v2"] {
            assert!(is_plain_name(good));
        }
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("m.yaml"), "x").unwrap();
        assert_eq!(find(dir.path(), "m"), Some(dir.path().join("m.yaml")));
        assert_eq!(find(dir.path(), "../m"), None);
        assert_eq!(find(dir.path(), "n"), None);
    }
}
