//! The six metrics of one run, named as in `metrics.md` and in every report, the extra
//! metrics beside them (`extra_metrics` in reports, never mixed with the six), and
//! [`AnyMetric`], either kind by name, with its unit and its direction of better.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The six MRPB metrics of one run. A metric that is undefined for the run (see `metrics.md`:
/// no record, a single record, zero travel time, no planner timing, no obstacle on the map) is
/// `None`, serialised as JSON `null`; it is never 0, NaN or infinity.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Metrics {
    /// `d_o`: the smallest distance to the closest obstacle over the run, metres.
    pub min_obstacle_distance: Option<f64>,
    /// `p_o`: share of the travel time spent within `d_safe` of an obstacle, percent.
    pub time_in_danger: Option<f64>,
    /// `T`: time from the first to the last record, seconds.
    pub travel_time: Option<f64>,
    /// `C`: mean compute time of the local planner per call, seconds.
    pub mean_planning_time: Option<f64>,
    /// `f_ps`: sum of the squared second differences of the positions, square metres.
    pub path_smoothness: Option<f64>,
    /// `f_vs`: mean absolute linear acceleration between consecutive records, m/s².
    pub velocity_smoothness: Option<f64>,
}

/// Which of the six metrics; [`Metric::ALL`] lists them in the order reports show them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Metric {
    MinObstacleDistance,
    TimeInDanger,
    TravelTime,
    MeanPlanningTime,
    PathSmoothness,
    VelocitySmoothness,
}

impl Metric {
    /// The six metrics, in report order.
    pub const ALL: [Metric; 6] = [
        Metric::MinObstacleDistance,
        Metric::TimeInDanger,
        Metric::TravelTime,
        Metric::MeanPlanningTime,
        Metric::PathSmoothness,
        Metric::VelocitySmoothness,
    ];

    /// The name used in reports, JSON keys and CSV headers.
    pub fn name(self) -> &'static str {
        match self {
            Metric::MinObstacleDistance => "min_obstacle_distance",
            Metric::TimeInDanger => "time_in_danger",
            Metric::TravelTime => "travel_time",
            Metric::MeanPlanningTime => "mean_planning_time",
            Metric::PathSmoothness => "path_smoothness",
            Metric::VelocitySmoothness => "velocity_smoothness",
        }
    }

    /// The unit of the metric's values.
    pub fn unit(self) -> &'static str {
        match self {
            Metric::MinObstacleDistance => "m",
            Metric::TimeInDanger => "%",
            Metric::TravelTime => "s",
            Metric::MeanPlanningTime => "s",
            Metric::PathSmoothness => "m^2",
            Metric::VelocitySmoothness => "m/s^2",
        }
    }

    /// The metric named `name` in reports, if any.
    pub fn from_name(name: &str) -> Option<Metric> {
        Metric::ALL.into_iter().find(|m| m.name() == name)
    }
}

impl std::fmt::Display for Metric {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl Metrics {
    /// The value of one metric.
    pub fn get(&self, metric: Metric) -> Option<f64> {
        match metric {
            Metric::MinObstacleDistance => self.min_obstacle_distance,
            Metric::TimeInDanger => self.time_in_danger,
            Metric::TravelTime => self.travel_time,
            Metric::MeanPlanningTime => self.mean_planning_time,
            Metric::PathSmoothness => self.path_smoothness,
            Metric::VelocitySmoothness => self.velocity_smoothness,
        }
    }
}

/// The extra metrics of one run, beside the six of MRPB (see `docs/metrics.md`). Each is
/// `None` (JSON `null`) where it is undefined; never NaN or infinite.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ExtraMetrics {
    /// Σ ‖x_{i+1} - x_i‖: the length of the driven path, metres.
    #[serde(default)]
    pub path_length: Option<f64>,
    /// The reference length (shortest collision-free grid path from start to goal for the
    /// robot's radius) over `path_length`; 1 is a perfect path.
    #[serde(default)]
    pub path_efficiency: Option<f64>,
    /// BARN-style normalised time: success × OT / clip(T, OT, 8 OT), OT = reference length /
    /// reference speed; in [0, 1], 1 the best.
    #[serde(default)]
    pub barn_score: Option<f64>,
    /// Mean absolute change of acceleration between consecutive accelerations, m/s³.
    #[serde(default)]
    pub jerk: Option<f64>,
    /// Σ |Δθ| (wrapped to (-π, π]) over `path_length`, rad/m.
    #[serde(default)]
    pub angle_over_length: Option<f64>,
    /// Time with speed |v| below 0.01 m/s, seconds.
    #[serde(default)]
    pub stop_time: Option<f64>,
    /// Contacts: maximal runs of consecutive records with `d` below the robot's radius.
    #[serde(default)]
    pub collisions: Option<u64>,
    /// nav2's recoveries during the run (the action feedback's `number_of_recoveries`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recoveries: Option<u64>,
    /// The smallest edge-to-edge distance to a person over the run, metres (negative: an
    /// overlap). The social metrics are `null` for a run where no person was seen.
    #[serde(default)]
    pub min_person_distance: Option<f64>,
    /// Share of the travel time with a person's centre within 0.45 m of the robot's (Hall's
    /// intimate zone), %.
    #[serde(default)]
    pub intimate_zone_time: Option<f64>,
    /// Share of the travel time with a person's centre within 1.2 m (the personal zone), %.
    #[serde(default)]
    pub personal_zone_time: Option<f64>,
    /// Entries into the personal zone; one less than 2 s after the previous exit continues it.
    #[serde(default)]
    pub personal_space_intrusions: Option<u64>,
    /// The smallest time to collision with a person on a closing course (closing faster than
    /// 0.05 m/s, within 5 s), seconds; `null` when none was.
    #[serde(default)]
    pub min_time_to_collision: Option<f64>,
    /// Entries into an overlap with a person (edge-to-edge distance at most 0).
    #[serde(default)]
    pub person_collisions: Option<u64>,
}

/// Which extra metric; [`ExtraMetric::ALL`] lists them in report order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ExtraMetric {
    PathLength,
    PathEfficiency,
    BarnScore,
    Jerk,
    AngleOverLength,
    StopTime,
    Collisions,
    Recoveries,
    MinPersonDistance,
    IntimateZoneTime,
    PersonalZoneTime,
    PersonalSpaceIntrusions,
    MinTimeToCollision,
    PersonCollisions,
}

impl ExtraMetric {
    pub const ALL: [ExtraMetric; 14] = [
        ExtraMetric::PathLength,
        ExtraMetric::PathEfficiency,
        ExtraMetric::BarnScore,
        ExtraMetric::Jerk,
        ExtraMetric::AngleOverLength,
        ExtraMetric::StopTime,
        ExtraMetric::Collisions,
        ExtraMetric::Recoveries,
        ExtraMetric::MinPersonDistance,
        ExtraMetric::IntimateZoneTime,
        ExtraMetric::PersonalZoneTime,
        ExtraMetric::PersonalSpaceIntrusions,
        ExtraMetric::MinTimeToCollision,
        ExtraMetric::PersonCollisions,
    ];

    /// The social metrics: those measured against the people the robot's tracker sees.
    pub const SOCIAL: [ExtraMetric; 6] = [
        ExtraMetric::MinPersonDistance,
        ExtraMetric::IntimateZoneTime,
        ExtraMetric::PersonalZoneTime,
        ExtraMetric::PersonalSpaceIntrusions,
        ExtraMetric::MinTimeToCollision,
        ExtraMetric::PersonCollisions,
    ];

    /// Whether this is one of the [`SOCIAL`](Self::SOCIAL) metrics.
    pub fn is_social(self) -> bool {
        ExtraMetric::SOCIAL.contains(&self)
    }

    pub fn name(self) -> &'static str {
        match self {
            ExtraMetric::PathLength => "path_length",
            ExtraMetric::PathEfficiency => "path_efficiency",
            ExtraMetric::BarnScore => "barn_score",
            ExtraMetric::Jerk => "jerk",
            ExtraMetric::AngleOverLength => "angle_over_length",
            ExtraMetric::StopTime => "stop_time",
            ExtraMetric::Collisions => "collisions",
            ExtraMetric::Recoveries => "recoveries",
            ExtraMetric::MinPersonDistance => "min_person_distance",
            ExtraMetric::IntimateZoneTime => "intimate_zone_time",
            ExtraMetric::PersonalZoneTime => "personal_zone_time",
            ExtraMetric::PersonalSpaceIntrusions => "personal_space_intrusions",
            ExtraMetric::MinTimeToCollision => "min_time_to_collision",
            ExtraMetric::PersonCollisions => "person_collisions",
        }
    }

    pub fn unit(self) -> &'static str {
        match self {
            ExtraMetric::PathLength => "m",
            ExtraMetric::PathEfficiency => "1",
            ExtraMetric::BarnScore => "1",
            ExtraMetric::Jerk => "m/s^3",
            ExtraMetric::AngleOverLength => "rad/m",
            ExtraMetric::StopTime => "s",
            ExtraMetric::Collisions => "count",
            ExtraMetric::Recoveries => "count",
            ExtraMetric::MinPersonDistance => "m",
            ExtraMetric::IntimateZoneTime => "%",
            ExtraMetric::PersonalZoneTime => "%",
            ExtraMetric::PersonalSpaceIntrusions => "count",
            ExtraMetric::MinTimeToCollision => "s",
            ExtraMetric::PersonCollisions => "count",
        }
    }
}

impl ExtraMetrics {
    /// The value of one extra metric (`collisions` as a number).
    pub fn get(&self, metric: ExtraMetric) -> Option<f64> {
        match metric {
            ExtraMetric::PathLength => self.path_length,
            ExtraMetric::PathEfficiency => self.path_efficiency,
            ExtraMetric::BarnScore => self.barn_score,
            ExtraMetric::Jerk => self.jerk,
            ExtraMetric::AngleOverLength => self.angle_over_length,
            ExtraMetric::StopTime => self.stop_time,
            ExtraMetric::Collisions => self.collisions.map(|c| c as f64),
            ExtraMetric::Recoveries => self.recoveries.map(|c| c as f64),
            ExtraMetric::MinPersonDistance => self.min_person_distance,
            ExtraMetric::IntimateZoneTime => self.intimate_zone_time,
            ExtraMetric::PersonalZoneTime => self.personal_zone_time,
            ExtraMetric::PersonalSpaceIntrusions => {
                self.personal_space_intrusions.map(|c| c as f64)
            }
            ExtraMetric::MinTimeToCollision => self.min_time_to_collision,
            ExtraMetric::PersonCollisions => self.person_collisions.map(|c| c as f64),
        }
    }
}

/// One of the six MRPB metrics or one of the extra metrics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum AnyMetric {
    Mrpb(Metric),
    Extra(ExtraMetric),
}

impl AnyMetric {
    /// The six, then the extra ones, in report order.
    pub fn all() -> impl Iterator<Item = AnyMetric> {
        Metric::ALL
            .into_iter()
            .map(AnyMetric::Mrpb)
            .chain(ExtraMetric::ALL.into_iter().map(AnyMetric::Extra))
    }

    pub fn name(self) -> &'static str {
        match self {
            AnyMetric::Mrpb(m) => m.name(),
            AnyMetric::Extra(m) => m.name(),
        }
    }

    pub fn unit(self) -> &'static str {
        match self {
            AnyMetric::Mrpb(m) => m.unit(),
            AnyMetric::Extra(m) => m.unit(),
        }
    }

    /// The metric named `name`, six or extra.
    pub fn from_name(name: &str) -> Option<AnyMetric> {
        AnyMetric::all().find(|m| m.name() == name)
    }

    /// Whether a lower value is better: true for all but the distances
    /// (`min_obstacle_distance`, `min_person_distance`), `path_efficiency`, `barn_score` and
    /// `min_time_to_collision` (higher is better for those).
    pub fn lower_is_better(self) -> bool {
        !matches!(
            self,
            AnyMetric::Mrpb(Metric::MinObstacleDistance)
                | AnyMetric::Extra(
                    ExtraMetric::PathEfficiency
                        | ExtraMetric::BarnScore
                        | ExtraMetric::MinPersonDistance
                        | ExtraMetric::MinTimeToCollision
                )
        )
    }

    /// The value in a run's metrics.
    pub fn get(self, metrics: &Metrics, extra: &ExtraMetrics) -> Option<f64> {
        match self {
            AnyMetric::Mrpb(m) => metrics.get(m),
            AnyMetric::Extra(m) => extra.get(m),
        }
    }
}

impl AnyMetric {
    /// The names of the sets of metrics [`AnyMetric::parse_list`] takes beside single names.
    pub const SETS: [&'static str; 3] = ["mrpb", "extra", "social"];

    /// Metrics named in a comma-separated list: metric names, or the sets `mrpb` (the six),
    /// `extra` (every extra metric) and `social` ([`ExtraMetric::SOCIAL`]); each once, in the
    /// order given. An unknown name is an error that lists the known ones.
    pub fn parse_list(text: &str) -> Result<Vec<AnyMetric>, String> {
        let mut out: Vec<AnyMetric> = Vec::new();
        for item in text.split(',').map(str::trim).filter(|i| !i.is_empty()) {
            let named: Vec<AnyMetric> = match item {
                "mrpb" => Metric::ALL.into_iter().map(AnyMetric::Mrpb).collect(),
                "extra" => ExtraMetric::ALL.into_iter().map(AnyMetric::Extra).collect(),
                "social" => ExtraMetric::SOCIAL
                    .into_iter()
                    .map(AnyMetric::Extra)
                    .collect(),
                name => match AnyMetric::from_name(name) {
                    Some(m) => vec![m],
                    None => {
                        let known: Vec<&str> = AnyMetric::all()
                            .map(|m| m.name())
                            .chain(AnyMetric::SETS)
                            .collect();
                        return Err(format!(
                            "unknown metric {name:?}: expected one of {}",
                            known.join(", ")
                        ));
                    }
                },
            };
            for m in named {
                if !out.contains(&m) {
                    out.push(m);
                }
            }
        }
        if out.is_empty() {
            return Err("no metric named".into());
        }
        Ok(out)
    }
}

/// Which runs a metric is read on under the default rule (`docs/metrics.md`, "Which runs
/// each metric is read on"): a run that failed early has a short travel time and a smooth
/// path because it stopped, so efficiency and smoothness are read on reached runs only;
/// safety (the social metrics among it), the planning time, the BARN score and the counts
/// on every run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReadOn {
    /// Every run, whatever its outcome.
    EveryRun,
    /// Runs that reached their goal (for a pair of runs: both reached).
    Reached,
}

impl AnyMetric {
    /// The runs this metric is read on under the default rule ([`ReadOn`]).
    pub fn read_on(self) -> ReadOn {
        match self {
            AnyMetric::Mrpb(
                Metric::MinObstacleDistance | Metric::TimeInDanger | Metric::MeanPlanningTime,
            )
            | AnyMetric::Extra(
                ExtraMetric::BarnScore
                | ExtraMetric::Collisions
                | ExtraMetric::Recoveries
                | ExtraMetric::MinPersonDistance
                | ExtraMetric::IntimateZoneTime
                | ExtraMetric::PersonalZoneTime
                | ExtraMetric::PersonalSpaceIntrusions
                | ExtraMetric::MinTimeToCollision
                | ExtraMetric::PersonCollisions,
            ) => ReadOn::EveryRun,
            AnyMetric::Mrpb(
                Metric::TravelTime | Metric::PathSmoothness | Metric::VelocitySmoothness,
            )
            | AnyMetric::Extra(
                ExtraMetric::PathLength
                | ExtraMetric::PathEfficiency
                | ExtraMetric::Jerk
                | ExtraMetric::AngleOverLength
                | ExtraMetric::StopTime,
            ) => ReadOn::Reached,
        }
    }
}

impl std::fmt::Display for AnyMetric {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_match_the_json_keys() {
        let m = Metrics {
            min_obstacle_distance: Some(1.0),
            time_in_danger: Some(2.0),
            travel_time: Some(3.0),
            mean_planning_time: Some(4.0),
            path_smoothness: Some(5.0),
            velocity_smoothness: Some(6.0),
        };
        let json = serde_json::to_value(m).unwrap();
        for (k, metric) in Metric::ALL.into_iter().enumerate() {
            assert_eq!(Metric::from_name(metric.name()), Some(metric));
            assert_eq!(json[metric.name()], (k + 1) as f64);
            assert_eq!(m.get(metric), Some((k + 1) as f64));
        }
        assert_eq!(json.as_object().unwrap().len(), 6);
    }

    #[test]
    fn absent_metrics_are_null_and_later_fields_are_tolerated() {
        let json = serde_json::to_string(&Metrics::default()).unwrap();
        assert_eq!(json.matches("null").count(), 6);
        // A newer agent may report more than the six; an older reader keeps the six.
        let m: Metrics = serde_json::from_str(r#"{"travel_time": 1, "jerk": 2}"#).unwrap();
        assert_eq!(m.travel_time, Some(1.0));
        assert_eq!(m.path_smoothness, None);
    }

    #[test]
    fn every_metric_has_one_name_and_a_direction() {
        let names: std::collections::BTreeSet<&str> = AnyMetric::all().map(|m| m.name()).collect();
        assert_eq!(names.len(), 20);
        for m in AnyMetric::all() {
            assert_eq!(AnyMetric::from_name(m.name()), Some(m));
        }
        let higher: Vec<&str> = AnyMetric::all()
            .filter(|m| !m.lower_is_better())
            .map(|m| m.name())
            .collect();
        assert_eq!(
            higher,
            [
                "min_obstacle_distance",
                "path_efficiency",
                "barn_score",
                "min_person_distance",
                "min_time_to_collision"
            ]
        );
        let json = serde_json::to_value(ExtraMetrics::default()).unwrap();
        for m in ExtraMetric::ALL {
            assert!(json[m.name()].is_null(), "{}", m.name());
        }
        let social: Vec<&str> = ExtraMetric::ALL
            .into_iter()
            .filter(|m| m.is_social())
            .map(|m| m.name())
            .collect();
        assert_eq!(
            social,
            [
                "min_person_distance",
                "intimate_zone_time",
                "personal_zone_time",
                "personal_space_intrusions",
                "min_time_to_collision",
                "person_collisions"
            ]
        );
        let e: ExtraMetrics = serde_json::from_str(r#"{"collisions": 2}"#).unwrap();
        assert_eq!(e.get(ExtraMetric::Collisions), Some(2.0));
    }

    #[test]
    fn metric_lists_name_metrics_and_sets() {
        let m = AnyMetric::parse_list("travel_time, social,travel_time").unwrap();
        assert_eq!(m.len(), 7);
        assert_eq!(m[0].name(), "travel_time");
        assert_eq!(m[1].name(), "min_person_distance");
        assert_eq!(AnyMetric::parse_list("mrpb").unwrap().len(), 6);
        assert_eq!(AnyMetric::parse_list("extra").unwrap().len(), 14);
        let e = AnyMetric::parse_list("jerk,speed").unwrap_err();
        assert!(e.contains("\"speed\"") && e.contains("social"), "{e}");
        assert!(AnyMetric::parse_list(" , ").is_err());
    }

    #[test]
    fn efficiency_and_smoothness_are_read_on_reached_runs() {
        let reached: Vec<&str> = AnyMetric::all()
            .filter(|m| m.read_on() == ReadOn::Reached)
            .map(|m| m.name())
            .collect();
        assert_eq!(
            reached,
            [
                "travel_time",
                "path_smoothness",
                "velocity_smoothness",
                "path_length",
                "path_efficiency",
                "jerk",
                "angle_over_length",
                "stop_time"
            ]
        );
    }
}
