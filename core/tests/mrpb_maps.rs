//! The MRPB maps that ship with the repository load as map_server loads them, and their
//! distance fields agree with a brute-force nearest-obstacle search.

use std::path::{Path, PathBuf};

use fleet_core::distance::DistanceField;
use fleet_core::geometry::Point2;
use fleet_core::map::{MapError, OccupancyGrid, UnknownCells};
use rand::{Rng, SeedableRng};

fn maps_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../maps/mrpb")
}

use fleet_core::map::MRPB_MAPS as MAPS;

/// Width, height and the offset of the first pixel, from the PGM header (P5: magic, width,
/// height, maxval, one whitespace byte, then the pixels), read independently of the decoder.
fn pgm_header(path: &Path) -> (u32, u32, usize) {
    let bytes = std::fs::read(path).unwrap();
    let mut pos = 0;
    let mut tokens = Vec::new();
    while tokens.len() < 4 {
        match bytes[pos] {
            b'#' => {
                while bytes[pos] != b'\n' {
                    pos += 1;
                }
            }
            c if c.is_ascii_whitespace() => pos += 1,
            _ => {
                let start = pos;
                while !bytes[pos].is_ascii_whitespace() {
                    pos += 1;
                }
                tokens.push(String::from_utf8_lossy(&bytes[start..pos]).into_owned());
            }
        }
    }
    assert_eq!(tokens[0], "P5");
    (
        tokens[1].parse().unwrap(),
        tokens[2].parse().unwrap(),
        pos + 1,
    )
}

#[test]
fn every_map_loads_with_its_size_resolution_and_origin() {
    for name in MAPS {
        let dir = maps_dir().join(name);
        let grid = OccupancyGrid::load_yaml(dir.join("map.yaml")).unwrap();
        let (w, h, _) = pgm_header(&dir.join("map.pgm"));
        assert_eq!(
            (grid.geometry.width, grid.geometry.height),
            (w, h),
            "{name}"
        );
        assert_eq!(grid.geometry.resolution, 0.05, "{name}");
        assert_eq!(
            fleet_core::geometry::yaw(&grid.geometry.origin),
            0.0,
            "{name}"
        );
        let occupied = grid.data.iter().filter(|&&v| v == 100).count();
        assert!(occupied > 0, "{name} has walls");
        assert!(
            grid.data.iter().all(|&v| v == 100 || v == 0 || v == -1),
            "{name} is trinary"
        );
    }
}

#[test]
fn pixel_values_map_to_occupancy_and_rows_flip() {
    // office02: 600 x 600, origin (-15, -15). Read raw pixels from the PGM (P5, 8-bit) and
    // check the conversion at random places against the rule 0 -> 100, 254 -> 0, 205 -> -1
    // (and 10, which one pixel has: occ = 0.96 -> 100).
    let dir = maps_dir().join("office02");
    let bytes = std::fs::read(dir.join("map.pgm")).unwrap();
    let (w, h, offset) = pgm_header(&dir.join("map.pgm"));
    let pixels = &bytes[offset..offset + (w * h) as usize];
    let grid = OccupancyGrid::load_yaml(dir.join("map.yaml")).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    for _ in 0..5000 {
        let (col, row) = (rng.gen_range(0..w), rng.gen_range(0..h));
        let p = pixels[(row * w + col) as usize];
        let want = match p {
            0 => 100,
            254 => 0,
            205 => -1,
            10 => 100,
            other => panic!("unexpected pixel {other}"),
        };
        let cell = grid.data[((h - 1 - row) * w + col) as usize];
        assert_eq!(cell, want, "pixel ({col}, {row})");
    }
}

#[test]
fn distance_field_of_a_real_map_matches_brute_force() {
    let grid = OccupancyGrid::load_yaml(maps_dir().join("shopping_mall/map.yaml")).unwrap();
    let field = DistanceField::from_grid(&grid, UnknownCells::Free);
    let g = grid.geometry;
    let obstacles: Vec<(i64, i64)> = (0..grid.data.len())
        .filter(|&k| grid.data[k] == 100)
        .map(|k| ((k % g.width as usize) as i64, (k / g.width as usize) as i64))
        .collect();
    let mut rng = rand::rngs::StdRng::seed_from_u64(2);
    for _ in 0..300 {
        let (i, j) = (rng.gen_range(0..g.width), rng.gen_range(0..g.height));
        let best = obstacles
            .iter()
            .map(|&(a, b)| ((a - i as i64).pow(2) + (b - j as i64).pow(2)) as f64)
            .fold(f64::INFINITY, f64::min);
        let want = best.sqrt() * g.resolution;
        let got = field.cell(i, j).unwrap();
        assert!(
            (got - want).abs() < 1e-5,
            "cell ({i}, {j}): {got} vs {want}"
        );
    }
}

#[test]
fn task_starts_and_goals_are_in_free_space() {
    let tasks = std::fs::read_to_string(maps_dir().join("tasks.csv")).unwrap();
    for line in tasks.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let grid = OccupancyGrid::load_yaml(maps_dir().join(f[0]).join("map.yaml")).unwrap();
        let field = DistanceField::from_grid(&grid, UnknownCells::Free);
        for (x, y) in [(f[2], f[3]), (f[5], f[6])] {
            let (x, y): (f64, f64) = (x.parse().unwrap(), y.parse().unwrap());
            let d = field.sample(Point2::new(x, y)).unwrap();
            // The Pioneer 3-DX the maps are sized for has a radius of about 0.25 m.
            assert!(d > 0.25, "{line}: d = {d} at ({x}, {y})");
        }
    }
}

#[test]
fn broken_map_files_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let yaml = "image: missing.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n\
                occupied_thresh: 0.65\nfree_thresh: 0.196\n";
    std::fs::write(dir.path().join("a.yaml"), yaml).unwrap();
    let err = OccupancyGrid::load_yaml(dir.path().join("a.yaml")).unwrap_err();
    assert!(matches!(err, MapError::Io { .. }), "{err}");
    assert!(err.to_string().contains("missing.pgm"), "{err}");

    // A truncated image: the header promises 100 x 100 pixels, 10 bytes follow.
    let mut pgm = b"P5\n100 100\n255\n".to_vec();
    pgm.extend_from_slice(&[254; 10]);
    std::fs::write(dir.path().join("cut.pgm"), pgm).unwrap();
    std::fs::write(dir.path().join("b.yaml"), yaml.replace("missing", "cut")).unwrap();
    let err = OccupancyGrid::load_yaml(dir.path().join("b.yaml")).unwrap_err();
    assert!(matches!(err, MapError::Image { .. }), "{err}");
    assert!(err.to_string().contains("cut.pgm"), "{err}");

    std::fs::write(dir.path().join("c.yaml"), "image: [oops\n").unwrap();
    let err = OccupancyGrid::load_yaml(dir.path().join("c.yaml")).unwrap_err();
    assert!(matches!(err, MapError::Yaml { .. }), "{err}");

    let err = OccupancyGrid::load_yaml(dir.path().join("none.yaml")).unwrap_err();
    assert!(err.to_string().contains("none.yaml"), "{err}");
}

#[test]
fn negated_pgm_with_rotated_origin() {
    // A 3 x 2 image, written by hand, white = occupied under negate. Top row: 255 0 0;
    // bottom row: 0 0 255. Origin rotated by 90 degrees.
    let dir = tempfile::tempdir().unwrap();
    let mut pgm = b"P5\n3 2\n255\n".to_vec();
    pgm.extend_from_slice(&[255, 0, 0, 0, 0, 255]);
    std::fs::write(dir.path().join("m.pgm"), pgm).unwrap();
    let yaml = "image: m.pgm\nresolution: 1.0\norigin: [10.0, 0.0, 1.5707963267948966]\n\
                negate: 1\noccupied_thresh: 0.65\nfree_thresh: 0.196\n";
    std::fs::write(dir.path().join("m.yaml"), yaml).unwrap();
    let grid = OccupancyGrid::load_yaml(dir.path().join("m.yaml")).unwrap();
    // Grid row 0 is the image's bottom row.
    assert_eq!(grid.data, vec![0, 0, 100, 100, 0, 0]);
    let field = DistanceField::from_grid(&grid, UnknownCells::Free);
    // Cell (0, 0) is free; its nearest obstacle is (0, 1), one cell away. With the origin
    // rotated by +90 degrees the grid's x axis is the map's +y, so cell (0, 0)'s centre is at
    // map (10 - 0.5, 0.5).
    let d = field.sample(Point2::new(9.5, 0.5)).unwrap();
    assert!((d - 1.0).abs() < 1e-9, "{d}");
    // Cell (2, 0), the obstacle, is at map (10 - 0.5, 2.5).
    assert!(field.sample(Point2::new(9.5, 2.5)).unwrap().abs() < 1e-9);
}
