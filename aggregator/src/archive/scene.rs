//! What the archive writes for Foxglove's 3D panel and the ROS tools, beside the records:
//! each robot's newest pose per batch (`geometry_msgs/msg/PoseStamped`), each run's path at
//! its end (`nav_msgs/msg/Path`), every map the runs drove on (`nav_msgs/msg/OccupancyGrid`,
//! in a frame of its own, `map/<name>`) and where each map lies in the `world` frame
//! (`tf2_msgs/msg/TFMessage` on `/tf_static`: maps side by side along x, 5 m apart, in the
//! order the session met them). Sans IO: messages are built from values, as CDR; the archive
//! decides when and where they go. The runs in progress ([`Trails`]) are kept on the senders'
//! side, the maps' placements ([`Placements`]) by the writer.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use fleet_core::map::OccupancyGrid;
use fleet_proto::archive::{map_frame, WORLD_FRAME};
use fleet_proto::report::SampleBatch;
use fleet_proto::ros::{self, Header, MapMetaData, Point, Pose, PoseStamped, Quaternion, Time};

/// The most poses a run's path keeps: past it, every other pose is dropped (the path keeps
/// its shape at half the density) and new poses are taken half as often.
pub const MAX_PATH_POSES: usize = 4096;

/// The most robots with a path in progress; a new robot past it gets no path (counted).
pub const MAX_TRAILS: usize = 16384;

/// The most runs of one robot whose paths are kept until their reports come: a run's report
/// may come after the next run's first records (the agent computes its reference path
/// first). A run past it drops the robot's oldest (counted).
pub const RUNS_PER_ROBOT: usize = 4;

/// Where a map with no grid is assumed to end, m: the next map is placed past it.
const UNKNOWN_MAP_WIDTH: f64 = 50.0;

/// The space between two maps in the world frame, m.
const MAP_GAP: f64 = 5.0;

/// A pose of a record: x, y, heading.
pub type Pose2 = [f64; 3];

/// The poses of one robot's run in progress.
#[derive(Debug, Default)]
pub struct Trail {
    pub run_id: String,
    pub map: Option<String>,
    /// Poses, with each one's time on the robot's clock.
    pub poses: Vec<(f64, Pose2)>,
    /// Take one pose in `stride`.
    stride: usize,
    /// Poses seen since the last one taken.
    skipped: usize,
}

impl Trail {
    fn push(&mut self, t: f64, pose: Pose2) {
        self.skipped += 1;
        if self.skipped < self.stride.max(1) {
            return;
        }
        self.skipped = 0;
        if self.poses.len() >= MAX_PATH_POSES {
            let mut k = 0;
            self.poses.retain(|_| {
                k += 1;
                k % 2 == 1
            });
            self.stride = self.stride.max(1) * 2;
        }
        self.poses.push((t, pose));
    }
}

/// The runs in progress, each robot's.
#[derive(Debug, Default)]
pub struct Trails {
    /// Each robot's runs in progress, oldest first.
    trails: HashMap<String, Vec<Trail>>,
    /// Robots that got no path because [`MAX_TRAILS`] were in progress, and runs whose path
    /// was dropped for a newer one of their robot ([`RUNS_PER_ROBOT`]).
    pub refused: u64,
}

impl Trails {
    /// Takes a batch's poses into its robot's run.
    pub fn batch(&mut self, batch: &SampleBatch) {
        let full = self.trails.len() >= MAX_TRAILS;
        let runs = match self.trails.get_mut(&batch.robot) {
            Some(t) => t,
            None if full => {
                self.refused += 1;
                return;
            }
            None => self.trails.entry(batch.robot.clone()).or_default(),
        };
        let at = match runs.iter().position(|t| t.run_id == batch.run_id) {
            Some(at) => at,
            None => {
                if runs.len() >= RUNS_PER_ROBOT {
                    runs.remove(0);
                    self.refused += 1;
                }
                runs.push(Trail {
                    run_id: batch.run_id.clone(),
                    ..Trail::default()
                });
                runs.len() - 1
            }
        };
        let trail = &mut runs[at];
        if batch.map.is_some() {
            trail.map = batch.map.clone();
        }
        for r in &batch.records {
            trail.push(r.t, [r.x, r.y, r.theta]);
        }
    }

    /// The path of `robot`'s run `run_id`, taken out, if its poses came.
    pub fn end_run(&mut self, robot: &str, run_id: &str) -> Option<Trail> {
        let runs = self.trails.get_mut(robot)?;
        let at = runs.iter().position(|t| t.run_id == run_id)?;
        let trail = runs.remove(at);
        if runs.is_empty() {
            self.trails.remove(robot);
        }
        Some(trail)
    }
}

/// Where each map's frame lies in the world frame.
#[derive(Debug, Default)]
pub struct Placements {
    /// Each map frame's offset along x in the world frame, by map name (`None`: the unknown map).
    placements: BTreeMap<Option<String>, f64>,
    next_x: f64,
}

impl Placements {
    /// The x offset of `map`'s frame in the world frame, placing it now if it is new (past
    /// the maps placed so far, by its grid's width).
    pub fn place(&mut self, map: Option<&str>, grid: Option<&OccupancyGrid>) -> f64 {
        let key = map.map(str::to_owned);
        if let Some(&x) = self.placements.get(&key) {
            return x;
        }
        let x = self.next_x;
        let (left, width) = match grid {
            Some(g) => {
                let geo = &g.geometry;
                (geo.origin.translation.x, geo.width as f64 * geo.resolution)
            }
            None => (0.0, UNKNOWN_MAP_WIDTH),
        };
        // The map's left edge at `x`.
        let offset = x - left.min(0.0);
        self.next_x = offset + left.max(0.0) + width + MAP_GAP;
        self.placements.insert(key, offset);
        offset
    }
}

/// A time as ROS has it, from nanoseconds since the epoch.
pub fn time_of(ns: u64) -> Time {
    Time {
        sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
        nanosec: (ns % 1_000_000_000) as u32,
    }
}

fn pose_of(p: &Pose2) -> Pose {
    Pose {
        position: Point {
            x: p[0],
            y: p[1],
            z: 0.0,
        },
        orientation: Quaternion::from_yaw(p[2]),
    }
}

/// The CDR of a message of the archive's own making (its types always encode).
fn cdr<T: serde::Serialize>(message: &T) -> Vec<u8> {
    ros::encode(message).unwrap_or_default()
}

/// The newest pose of a batch, stamped `ns` (its receipt), in its map's frame.
pub fn pose_message(batch: &SampleBatch, ns: u64) -> Option<Vec<u8>> {
    let r = batch.records.last()?;
    Some(cdr(&PoseStamped {
        header: Header {
            stamp: time_of(ns),
            frame_id: map_frame(batch.map.as_deref()),
        },
        pose: pose_of(&[r.x, r.y, r.theta]),
    }))
}

/// A run's path, stamped `ns`, in the frame of its map; each pose keeps its record's time on
/// the robot's clock.
pub fn path_message(trail: &Trail, map: Option<&str>, ns: u64) -> Vec<u8> {
    let frame = map_frame(map);
    cdr(&ros::Path {
        header: Header {
            stamp: time_of(ns),
            frame_id: frame.clone(),
        },
        poses: trail
            .poses
            .iter()
            .map(|(t, p)| PoseStamped {
                header: Header {
                    stamp: Time::from_seconds(*t),
                    frame_id: frame.clone(),
                },
                pose: pose_of(p),
            })
            .collect(),
    })
}

/// A map's grid in its own frame, stamped `ns`.
pub fn grid_message(map: &str, grid: &Arc<OccupancyGrid>, ns: u64) -> Vec<u8> {
    let geo = &grid.geometry;
    let origin = &geo.origin;
    cdr(&ros::OccupancyGrid {
        header: Header {
            stamp: time_of(ns),
            frame_id: map_frame(Some(map)),
        },
        info: MapMetaData {
            map_load_time: time_of(ns),
            resolution: geo.resolution as f32,
            width: geo.width,
            height: geo.height,
            origin: pose_of(&[
                origin.translation.x,
                origin.translation.y,
                origin.rotation.angle(),
            ]),
        },
        data: grid.data.clone(),
    })
}

/// The static transform placing `map`'s frame at `x` along the world frame's x axis.
pub fn placement_message(map: Option<&str>, x: f64, ns: u64) -> Vec<u8> {
    cdr(&ros::TFMessage {
        transforms: vec![ros::TransformStamped {
            header: Header {
                stamp: time_of(ns),
                frame_id: WORLD_FRAME.to_owned(),
            },
            child_frame_id: map_frame(map),
            transform: ros::Transform {
                translation: ros::Vector3 { x, y: 0.0, z: 0.0 },
                rotation: Quaternion::default(),
            },
        }],
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use fleet_proto::report::Record;

    fn batch(run: &str, n: usize) -> SampleBatch {
        batch_from(run, 0, n)
    }

    fn batch_from(run: &str, first: usize, n: usize) -> SampleBatch {
        SampleBatch {
            robot: "bot".into(),
            run_id: run.into(),
            map: Some("m".into()),
            seq: 0,
            records: (first..first + n)
                .map(|k| Record {
                    t: k as f64,
                    x: k as f64,
                    ..Record::default()
                })
                .collect(),
            dropped: 0,
            wall_offset: None,
        }
    }

    #[test]
    fn a_long_run_keeps_its_ends_and_a_bounded_path() {
        let mut s = Trails::default();
        for b in 0..10 {
            s.batch(&batch_from("r1", b * 2000, 2000));
        }
        let t = s.end_run("bot", "r1").unwrap();
        assert!(t.poses.len() <= MAX_PATH_POSES && t.poses.len() > MAX_PATH_POSES / 4);
        assert_eq!(t.poses[0].1[0], 0.0);
        // Taken evenly: consecutive poses equally far apart.
        let gaps: Vec<f64> = t.poses.windows(2).map(|w| w[1].0 - w[0].0).collect();
        assert!(
            gaps.iter().all(|&g| g == gaps[0] || g == gaps[0] * 2.0),
            "{gaps:?}"
        );
        assert!(s.end_run("bot", "r1").is_none());
    }

    #[test]
    fn a_runs_path_waits_for_its_report_past_the_next_runs_start() {
        let mut s = Trails::default();
        s.batch(&batch("r1", 3));
        s.batch(&batch("r2", 2));
        assert_eq!(s.end_run("bot", "r1").unwrap().poses.len(), 3);
        assert!(s.end_run("bot", "r1").is_none());
        assert_eq!(s.end_run("bot", "r2").unwrap().poses.len(), 2);
        // At most RUNS_PER_ROBOT in progress: the oldest goes.
        for k in 0..=RUNS_PER_ROBOT {
            s.batch(&batch(&format!("q{k}"), 1));
        }
        assert!(s.end_run("bot", "q0").is_none());
        assert!(s.end_run("bot", "q1").is_some());
        assert_eq!(s.refused, 1);
    }

    #[test]
    fn maps_are_placed_side_by_side_once_each() {
        let mut s = Placements::default();
        assert_eq!(s.place(Some("a"), None), 0.0);
        assert_eq!(s.place(None, None), UNKNOWN_MAP_WIDTH + MAP_GAP);
        assert_eq!(s.place(Some("a"), None), 0.0);
        assert_eq!(
            s.place(Some("b"), None),
            2.0 * (UNKNOWN_MAP_WIDTH + MAP_GAP)
        );
    }
}
