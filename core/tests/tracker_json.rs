//! Whatever the robot sends, every report the run tracker emits and every run it holds (the
//! agent's checkpoint) serialises to JSON and reads back equal: no NaN, no infinity, which
//! JSON would turn into `null` and an aggregator would refuse.

use std::sync::Arc;

use fleet_core::distance::DistanceField;
use fleet_core::geometry::Pose2;
use fleet_core::map::GridGeometry;
use fleet_core::runs::{ActiveRun, Output, PoseSource, RunTracker, TrackerConfig};
use fleet_core::topics::Input;
use fleet_proto::report::{RunEvent, RunReport, SampleBatch};
use nalgebra::{Complex, Isometry2, Translation2, UnitComplex};
use proptest::prelude::*;
use serde::de::DeserializeOwned;
use serde::Serialize;

/// A number a robot might send: ordinary, huge, or not a number at all.
fn value() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -20.0..20.0_f64,
        1 => prop_oneof![1e150..1e308_f64, -1e308..-1e150_f64],
        1 => Just(f64::MAX),
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(0.0),
    ]
}

/// A stamp: the robot's clock as it goes (`None`), or any value.
fn stamp() -> impl Strategy<Value = Option<f64>> {
    prop_oneof![6 => Just(None), 1 => value().prop_map(Some)]
}

#[derive(Debug, Clone)]
enum Step {
    Odometry {
        stamp: Option<f64>,
        x: f64,
        y: f64,
        theta: f64,
        v: f64,
        omega: f64,
    },
    Command {
        stamped: bool,
        stamp: Option<f64>,
    },
    ComputeTime(f64),
    Goal {
        stamp: Option<f64>,
        x: f64,
        y: f64,
        theta: f64,
        /// A quaternion of NaNs, as a robot may send it.
        nan_rotation: bool,
    },
    End,
}

fn step() -> impl Strategy<Value = Step> {
    prop_oneof![
        6 => (stamp(), value(), value(), value(), value(), value()).prop_map(
            |(stamp, x, y, theta, v, omega)| Step::Odometry { stamp, x, y, theta, v, omega }
        ),
        6 => (any::<bool>(), stamp()).prop_map(|(stamped, stamp)| Step::Command { stamped, stamp }),
        2 => value().prop_map(Step::ComputeTime),
        2 => (stamp(), value(), value(), value(), any::<bool>()).prop_map(
            |(stamp, x, y, theta, nan_rotation)| Step::Goal { stamp, x, y, theta, nan_rotation }
        ),
        1 => Just(Step::End),
    ]
}

fn pose(x: f64, y: f64, theta: f64, nan_rotation: bool) -> Pose2 {
    let rotation = if nan_rotation {
        UnitComplex::new_unchecked(Complex::new(f64::NAN, f64::NAN))
    } else {
        UnitComplex::new(theta)
    };
    Isometry2::from_parts(Translation2::new(x, y), rotation)
}

fn input(step: &Step, clock: f64) -> Input {
    match *step {
        Step::Odometry {
            stamp,
            x,
            y,
            theta,
            v,
            omega,
        } => Input::Odometry {
            stamp: stamp.unwrap_or(clock),
            frame: "map".into(),
            child_frame: "base_link".into(),
            pose: pose(x, y, theta, false),
            v,
            omega,
        },
        Step::Command { stamped, stamp } => Input::Command {
            stamp: stamped.then(|| stamp.unwrap_or(clock)),
        },
        Step::ComputeTime(c) => Input::ComputeTime(c),
        Step::Goal {
            stamp,
            x,
            y,
            theta,
            nan_rotation,
        } => Input::Goal {
            stamp: stamp.unwrap_or(clock),
            frame: "map".into(),
            pose: pose(x, y, theta, nan_rotation),
        },
        Step::End => Input::RunEvent(RunEvent {
            event: "end".into(),
            outcome: None,
            ..RunEvent::default()
        }),
    }
}

/// `value` written as JSON and read back: equal (so no NaN is left, NaN being unequal to
/// itself), with no `null` where a number was.
fn reads_back<T: Serialize + DeserializeOwned + PartialEq + std::fmt::Debug>(
    value: &T,
) -> Result<(), TestCaseError> {
    let json = serde_json::to_string(value).map_err(|e| TestCaseError::fail(e.to_string()))?;
    let back: T =
        serde_json::from_str(&json).map_err(|e| TestCaseError::fail(format!("{e}: {json}")))?;
    prop_assert_eq!(&back, value, "{}", json);
    Ok(())
}

fn tracker() -> RunTracker {
    let mut t = RunTracker::new(TrackerConfig {
        pose_source: PoseSource::Odom,
        ..TrackerConfig::new("bot", "dwa")
    })
    .expect("settings");
    let geometry = GridGeometry {
        resolution: 0.5,
        width: 40,
        height: 40,
        origin: Pose2::identity(),
    };
    let mask: Vec<bool> = (0..1600).map(|k| k % 40 == 0).collect();
    t.set_field(Arc::new(DistanceField::from_mask(geometry, &mask)));
    t
}

fn check(out: &[Output], active: Option<&ActiveRun>) -> Result<(), TestCaseError> {
    for o in out {
        match o {
            Output::RunEnded(report) => reads_back::<RunReport>(report)?,
            Output::Samples(batch) => reads_back::<SampleBatch>(batch)?,
            _ => {}
        }
    }
    if let Some(run) = active {
        reads_back::<ActiveRun>(run)?;
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1000))]
    #[test]
    fn every_report_and_checkpoint_reads_back(steps in proptest::collection::vec(step(), 1..80)) {
        let mut t = tracker();
        let mut n = 0;
        for (k, s) in steps.iter().enumerate() {
            let out = t.handle(input(s, 1000.0 + 0.05 * k as f64), || {
                n += 1;
                format!("run-{n}")
            });
            check(&out, t.active())?;
        }
        let out = t.shutdown();
        check(&out, None)?;
    }
}

#[test]
fn a_goal_that_json_cannot_carry_is_refused_on_the_goal_topic() {
    for goal in [
        pose(1.0, 1.0, 0.0, true),
        pose(f64::NAN, 1.0, 0.0, false),
        pose(1.0, f64::INFINITY, 0.0, false),
    ] {
        let mut t = tracker();
        let out = t.handle(
            Input::Goal {
                stamp: 10.0,
                frame: "map".into(),
                pose: goal,
            },
            || "run".into(),
        );
        assert!(out.is_empty(), "{out:?}");
        assert!(t.active().is_none());
        assert_eq!(t.counters().rejected_messages["goal_pose"], 1);
    }
}

#[test]
fn path_smoothness_on_positions_of_1e200_is_none_not_infinity() {
    let mut t = tracker();
    let mut out = t.handle(
        Input::Goal {
            stamp: 10.0,
            frame: "map".into(),
            pose: pose(5.0, 5.0, 0.0, false),
        },
        || "run".into(),
    );
    for (k, x) in [1e200, 3e200, 1e200, 3e200].into_iter().enumerate() {
        let stamp = 10.0 + 0.1 * (k + 1) as f64;
        for input in [
            Input::Odometry {
                stamp,
                frame: "map".into(),
                child_frame: "base_link".into(),
                pose: pose(x, 3.0, 0.0, false),
                v: 0.5,
                omega: 0.0,
            },
            Input::Command { stamp: None },
        ] {
            out.extend(t.handle(input, || "run".into()));
        }
    }
    let run = t
        .active()
        .unwrap_or_else(|| panic!("the run goes on: {out:?}"));
    assert_eq!(run.engine.records(), 4);
    let report = run
        .clone()
        .into_report(fleet_proto::report::Outcome::Aborted, "test");
    assert_eq!(report.metrics.path_smoothness, None);
    assert_eq!(
        report.metrics.travel_time.map(|t| (t * 10.0).round()),
        Some(3.0)
    );
    let json = serde_json::to_string(&report).unwrap();
    assert_eq!(serde_json::from_str::<RunReport>(&json).unwrap(), report);
}
