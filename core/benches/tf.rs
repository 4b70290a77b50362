//! A TF lookup per record, as the agent does it for a nav2 robot: the base's pose in the map
//! through `map -> odom` (20 Hz) and `odom -> base_footprint` (50 Hz), 10 s of history, at a
//! stamp between transforms, then a point of the base (a laser beam's end) into the map.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use fleet_core::tf::{yaw_rotation, TfBuffer, Transform3};
use nalgebra::{Point3, Translation3};

fn buffer() -> TfBuffer {
    let mut tf = TfBuffer::default();
    for k in 0..500 {
        let t = k as f64 * 0.02;
        let odom = Transform3::from_parts(
            Translation3::new(0.5 * t, 0.1 * t, 0.0),
            yaw_rotation(0.05 * t),
        );
        tf.insert("odom", "base_footprint", t, odom, false)
            .expect("valid transform");
        if k % 5 == 0 {
            let drift = Transform3::from_parts(
                Translation3::new(2.0 + 0.001 * t, -1.0, 0.0),
                yaw_rotation(0.3 + 0.0001 * t),
            );
            tf.insert("map", "odom", t, drift, false)
                .expect("valid transform");
        }
    }
    tf.insert(
        "base_footprint",
        "base_scan",
        0.0,
        Transform3::from_parts(Translation3::new(0.1, 0.0, 0.2), yaw_rotation(0.0)),
        true,
    )
    .expect("valid transform");
    tf
}

fn bench(c: &mut Criterion) {
    let tf = buffer();
    let mut g = c.benchmark_group("tf");
    g.throughput(Throughput::Elements(1));
    let mut k = 0_u64;
    g.bench_function("lookup map<-base_footprint and transform a point", |b| {
        b.iter(|| {
            k = (k + 7919) % 9000;
            let stamp = 0.5 + k as f64 * 0.001 + 0.0003;
            let pose = tf
                .lookup(black_box("map"), black_box("base_footprint"), stamp)
                .expect("within the history");
            black_box(pose * Point3::new(1.0, 0.5, 0.0))
        })
    });
    g.bench_function("planar pose map<-base_footprint", |b| {
        b.iter(|| {
            k = (k + 7919) % 9000;
            let stamp = 0.5 + k as f64 * 0.001 + 0.0003;
            black_box(
                tf.lookup_planar(black_box("map"), black_box("base_footprint"), stamp)
                    .expect("within the history"),
            )
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
