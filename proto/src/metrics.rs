//! The six metrics of one run, named as in `metrics.md` and in every report.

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
}
