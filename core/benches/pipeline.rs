//! Records through the whole agent pipeline, as the live agent runs it on one core: decode the
//! CDR odometry and command, pair the command with the latest odometry, sample the distance
//! field of the `office02` map, update the metrics engine, batch the live record.

use std::hint::black_box;
use std::sync::Arc;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use fleet_core::distance::DistanceField;
use fleet_core::map::{OccupancyGrid, UnknownCells};
use fleet_core::runs::{RunTracker, TrackerConfig};
use fleet_core::topics::{decode, CmdVelType, Input, Topic};
use fleet_proto::ros;

fn odom(t: f64, x: f64, y: f64) -> Vec<u8> {
    ros::encode(&ros::Odometry::planar(
        ros::Header::at(t, "map"),
        x,
        y,
        0.3,
        0.4,
        0.1,
    ))
    .expect("encodes")
}

fn bench(c: &mut Criterion) {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../maps/mrpb/office02/map.yaml");
    let grid = OccupancyGrid::load_yaml(path).expect("office02 ships with the repository");
    let field = Arc::new(DistanceField::from_grid(&grid, UnknownCells::Free));
    let n = 4096;
    let odoms: Vec<Vec<u8>> = (0..n)
        .map(|k| {
            let s = k as f64 * 0.01;
            odom(
                1000.0 + k as f64 * 0.05,
                -5.0 + 3.0 * s.sin(),
                -5.0 + 3.0 * s.cos(),
            )
        })
        .collect();
    let cmd = ros::encode(&ros::Twist::default()).expect("encodes");
    let goal = ros::encode(&ros::PoseStamped::default()).expect("encodes");

    let mut g = c.benchmark_group("agent_pipeline");
    g.throughput(Throughput::Elements(1));
    g.bench_function("odometry_and_command_to_record", |b| {
        let mut config = TrackerConfig::new("bench", "dwa");
        config.run_timeout = 1e12;
        let mut tracker = RunTracker::new(config).expect("valid settings");
        tracker.set_field(field.clone());
        let goal = decode(Topic::Goal, &goal, "", CmdVelType::Auto).expect("goal");
        let Input::Goal { mut pose, .. } = goal else {
            unreachable!()
        };
        pose.translation.x = 50.0;
        tracker.handle(
            Input::Goal {
                stamp: 0.0,
                frame: String::new(),
                pose,
            },
            || "run".into(),
        );
        let mut k = 0_usize;
        // Time goes on across iterations: replay the odometry with a growing offset.
        let mut lap = 0.0;
        b.iter(|| {
            let i = k % n;
            if i == 0 && k > 0 {
                lap += n as f64 * 0.05;
            }
            k += 1;
            let mut o =
                decode(Topic::Odometry, black_box(&odoms[i]), "", CmdVelType::Auto).expect("odom");
            if let Input::Odometry { stamp, .. } = &mut o {
                *stamp += lap;
            }
            black_box(tracker.handle(o, String::new));
            let c = decode(Topic::CmdVel, black_box(&cmd), "", CmdVelType::Auto).expect("cmd");
            black_box(tracker.handle(c, String::new));
            if k.is_multiple_of(256) {
                black_box(tracker.take_batch());
            }
        });
        black_box(tracker.active().map(|r| r.engine.records()));
    });

    // A nav2 robot's local costmap, five times a second: the 200 x 200 message decoded, then
    // its field built (what `--distance-from local-costmap` costs per costmap).
    let (n, w) = (200_usize, grid.geometry.width as usize);
    let costmap = ros::encode(&ros::OccupancyGrid {
        header: ros::Header::at(1000.0, "odom"),
        info: ros::MapMetaData {
            resolution: grid.geometry.resolution as f32,
            width: n as u32,
            height: n as u32,
            ..Default::default()
        },
        data: (0..n * n)
            .map(|k| grid.data[(k / n + 100) * w + k % n + 100])
            .collect(),
    })
    .expect("encodes");
    g.bench_function("costmap_200x200_decode", |b| {
        b.iter(|| decode(Topic::Costmap, black_box(&costmap), "", CmdVelType::Auto).expect("grid"))
    });
    g.bench_function("costmap_200x200_decode_and_field", |b| {
        b.iter(|| {
            let Input::Costmap { grid, .. } =
                decode(Topic::Costmap, black_box(&costmap), "", CmdVelType::Auto).expect("grid")
            else {
                unreachable!("a costmap decodes as one")
            };
            DistanceField::from_costmap(&grid, 100)
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
