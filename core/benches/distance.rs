//! Distance transform throughput: the 760 x 760 `shopping_mall` map, a 4000 x 4000 grid with
//! 2% random obstacles (and one with 0.01%, nearly empty), and a local costmap's 200 x 200
//! window of the mall (what the agent builds five times a second with `--distance-from
//! local-costmap`), also as the agent reads it: computed only at the cells its records sample.
//! Criterion reports cells per second (`Melem/s` = Mcells/s).

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use fleet_core::distance::DistanceField;
use fleet_core::geometry::Pose2;
use fleet_core::map::{GridGeometry, OccupancyGrid, UnknownCells};
use rand::{Rng, SeedableRng};

fn maps_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../maps/mrpb")
}

fn bench(c: &mut Criterion) {
    let mall = OccupancyGrid::load_yaml(maps_dir().join("shopping_mall/map.yaml"))
        .expect("the shopping_mall map ships with the repository");
    let mut g = c.benchmark_group("distance_transform");
    g.throughput(Throughput::Elements(mall.data.len() as u64));
    g.bench_function("shopping_mall_760x760", |b| {
        b.iter(|| DistanceField::from_grid(&mall, UnknownCells::Free))
    });

    // A 200 x 200 window of the mall around its centre, its lethal cells the obstacles.
    let (mw, n) = (mall.geometry.width as usize, 200_usize);
    let (i0, j0) = (mw / 2 - n / 2, mall.geometry.height as usize / 2 - n / 2);
    let window: Vec<i8> = (0..n * n)
        .map(|k| mall.data[(j0 + k / n) * mw + i0 + k % n])
        .collect();
    let costmap = OccupancyGrid::new(
        GridGeometry {
            width: n as u32,
            height: n as u32,
            ..mall.geometry
        },
        window,
    )
    .expect("valid window");
    g.throughput(Throughput::Elements((n * n) as u64));
    g.bench_function("local_costmap_200x200", |b| {
        b.iter(|| DistanceField::from_costmap(&costmap, 100))
    });

    // What the agent does with each such costmap: keeps its obstacles by column and reads
    // the field at the poses of the records until the next costmap (ten, 1.5 cm apart).
    g.throughput(Throughput::Elements((n * n) as u64));
    g.bench_function("local_costmap_200x200_sampled_10_poses", |b| {
        let centre = costmap.geometry.origin
            * fleet_core::geometry::Point2::new(
                n as f64 * 0.5 * costmap.geometry.resolution,
                n as f64 * 0.5 * costmap.geometry.resolution,
            );
        b.iter(|| {
            let field = DistanceField::sampled_from_costmap(&costmap, 100);
            (0..10)
                .map(|k| {
                    let p = centre + nalgebra::Vector2::new(0.015 * k as f64, 0.004 * k as f64);
                    field.sample(p).unwrap_or(0.0)
                })
                .sum::<f64>()
        })
    });

    let (w, h) = (4000_u32, 4000_u32);
    let mut rng = rand::rngs::StdRng::seed_from_u64(42);
    let data: Vec<i8> = (0..w * h)
        .map(|_| if rng.gen_bool(0.02) { 100 } else { 0 })
        .collect();
    let geometry = GridGeometry {
        resolution: 0.05,
        width: w,
        height: h,
        origin: Pose2::identity(),
    };
    let big = OccupancyGrid::new(geometry, data).expect("valid grid");
    g.throughput(Throughput::Elements(big.data.len() as u64));
    g.sample_size(10);
    g.bench_function("random_4000x4000_2pct", |b| {
        b.iter(|| DistanceField::from_grid(&big, UnknownCells::Free))
    });

    // The same size nearly empty (0.01%): every row far from its obstacles, the envelope's case.
    let data: Vec<i8> = (0..w * h)
        .map(|_| if rng.gen_bool(0.0001) { 100 } else { 0 })
        .collect();
    let open = OccupancyGrid::new(geometry, data).expect("valid grid");
    g.bench_function("random_4000x4000_0.01pct", |b| {
        b.iter(|| DistanceField::from_grid(&open, UnknownCells::Free))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
