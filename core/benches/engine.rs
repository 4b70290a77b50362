//! One record through the metrics engine, with the distance sampled (bicubic) from the field of
//! the `office02` map at the record's position, as `fleet-agent evaluate --map` and the live
//! agent do it.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use fleet_core::distance::DistanceField;
use fleet_core::geometry::Point2;
use fleet_core::map::{OccupancyGrid, UnknownCells};
use fleet_core::metrics::{MetricsEngine, Record};
use fleet_proto::report::Person;

fn bench(c: &mut Criterion) {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../maps/mrpb/office02/map.yaml");
    let grid = OccupancyGrid::load_yaml(path).expect("the office02 map ships with the repository");
    let field = DistanceField::from_grid(&grid, UnknownCells::Free);
    // A path that wanders over the map, precomputed so that only the engine is measured.
    let poses: Vec<(f64, f64)> = (0..4096)
        .map(|k| {
            let s = k as f64 * 0.01;
            (
                -12.0 + 24.0 * (0.5 + 0.5 * (s * 0.7).sin()),
                -12.0 + 24.0 * (0.5 + 0.5 * (s * 1.3).cos()),
            )
        })
        .collect();
    let mut g = c.benchmark_group("engine");
    g.throughput(Throughput::Elements(1));
    g.bench_function("record_with_bicubic_sample", |b| {
        let mut engine = MetricsEngine::new(0.5).expect("valid d_safe");
        let mut k = 0_usize;
        let mut t = 0.0;
        b.iter(|| {
            let (x, y) = poses[k & 4095];
            k += 1;
            t += 0.05;
            let d = field.sample(Point2::new(black_box(x), black_box(y)));
            let r = Record {
                people: Vec::new(),
                t,
                x,
                y,
                theta: 0.0,
                v: 0.4,
                omega: 0.1,
                d,
                c: Some(0.002),
            };
            let _ = engine.push(black_box(&r));
        });
        black_box(engine.metrics());
    });
    // The same, with 20 people around (a crowd scattered over the map, walking): the social
    // metrics' nearest person and times to collision on every record.
    let crowd: Vec<Person> = (0..20)
        .map(|k| {
            let a = k as f64 * 0.7;
            Person {
                x: -10.0 + (k as f64 * 1.1) % 20.0,
                y: -10.0 + (k as f64 * 3.7) % 20.0,
                vx: 0.8 * a.cos(),
                vy: 0.8 * a.sin(),
            }
        })
        .collect();
    g.bench_function("record_with_bicubic_sample_and_20_people", |b| {
        let mut engine = MetricsEngine::with_robot_radius(0.5, 0.25).expect("valid settings");
        let mut r = Record {
            people: crowd.clone(),
            ..Record::default()
        };
        let mut k = 0_usize;
        let mut t = 0.0;
        b.iter(|| {
            let (x, y) = poses[k & 4095];
            k += 1;
            t += 0.05;
            r.t = t;
            r.x = x;
            r.y = y;
            r.theta = k as f64 * 0.001;
            r.v = 0.4;
            r.c = Some(0.002);
            r.d = field.sample(Point2::new(black_box(x), black_box(y)));
            let _ = engine.push(black_box(&r));
        });
        black_box(engine.extra_metrics());
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
