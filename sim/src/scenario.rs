//! Tasks: where a robot starts and where it must go. The MRPB task list (embedded from
//! `maps/mrpb/tasks.csv`), random reachable tasks from a seeded generator, and the
//! preparation of a task for an episode: its global path and its timeout.
//!
//! A task whose start or goal lies in an obstacle or its inflation, or whose goal cannot be
//! reached, is an error value ([`ScenarioError::Path`]), for the caller to warn about and skip.
//!
//! **Timeout rule**: a task's timeout is `max(60 s, 4 × global path length / v_max)`
//! ([`TimeoutRule::default`]): four times the time the robot would take along the A* path at
//! full speed, and never less than a minute, so that a planner that slows down in clutter or
//! turns on the spot still has time while one that is stuck does not run forever.
//!
//! ```
//! use fleet_sim::maps::SimMap;
//! use fleet_sim::robot::RobotLimits;
//! use fleet_sim::scenario::{mrpb_tasks_for, TaskPlanner};
//!
//! let map = SimMap::builtin("room02")?;
//! let mut planner = TaskPlanner::new(&map, RobotLimits::default())?;
//! for task in mrpb_tasks_for("room02")? {
//!     let prepared = planner.prepare(&task)?;
//!     assert!(prepared.timeout >= 60.0);
//! }
//! let random = planner.random_tasks(3, 7)?;
//! assert_eq!(random.len(), 3);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use fleet_core::geometry::{pose, Pose2};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::global_path::{AStarConfig, GlobalPath, PathError, PathPlanner};
use crate::maps::SimMap;
use crate::robot::{position, RobotError, RobotLimits};

/// The MRPB task list as shipped in `maps/mrpb/tasks.csv`:
/// `map,test,start_x,start_y,start_yaw,goal_x,goal_y,goal_yaw`.
pub const MRPB_TASKS_CSV: &str = include_str!("../../maps/mrpb/tasks.csv");

/// A navigation task: drive from `start` to `goal` on `map`.
#[derive(Debug, Clone, PartialEq)]
pub struct Task {
    /// Name of the map the task is for.
    pub map: String,
    /// The task's name within its map (`1`, `2`, `3` in MRPB; `random-K` for random ones).
    pub test: String,
    /// Where the robot starts, at rest.
    pub start: Pose2,
    /// Where it must go (the heading is not judged).
    pub goal: Pose2,
}

/// Why tasks could not be had.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    /// A line of a task list is malformed.
    #[error("tasks CSV line {line}: {reason}")]
    Csv {
        /// Line number, from 1.
        line: usize,
        /// What is wrong with it.
        reason: String,
    },
    /// The MRPB list has no task for this map.
    #[error("no MRPB task for map `{0}`")]
    NoTasks(String),
    /// A task was given to the planner of another map.
    #[error("task {map}/{test} is for map `{map}`, not `{given}`")]
    WrongMap {
        /// The task's map.
        map: String,
        /// The task's name.
        test: String,
        /// The planner's map.
        given: String,
    },
    /// The task's start or goal is blocked, or the goal is unreachable.
    #[error("task {map}/{test}: {source}")]
    Path {
        /// The task's map.
        map: String,
        /// The task's name.
        test: String,
        /// Why there is no path.
        source: PathError,
    },
    /// No random task could be drawn.
    #[error("map `{map}`: no reachable start/goal pair at least {min_distance} m apart found from {attempts} random starts")]
    NoRandomTask {
        /// The map.
        map: String,
        /// The distance asked for between start and goal, m.
        min_distance: f64,
        /// Random starts tried.
        attempts: usize,
    },
    /// The robot limits are not valid.
    #[error("bad robot limits: {0}")]
    Robot(#[from] RobotError),
    /// The A* settings are not valid.
    #[error("bad A* settings: {0}")]
    AStar(PathError),
}

/// Parses a task list in the format of [`MRPB_TASKS_CSV`] (a header line, then one task a
/// line; blank lines are skipped).
pub fn parse_tasks(text: &str) -> Result<Vec<Task>, ScenarioError> {
    let mut lines = text.lines().enumerate();
    let header = lines
        .by_ref()
        .find(|(_, l)| !l.trim().is_empty())
        .ok_or(ScenarioError::Csv {
            line: 1,
            reason: "no header line".into(),
        })?;
    let expected = "map,test,start_x,start_y,start_yaw,goal_x,goal_y,goal_yaw";
    let got: String = header
        .1
        .split(',')
        .map(str::trim)
        .collect::<Vec<_>>()
        .join(",");
    if got != expected {
        return Err(ScenarioError::Csv {
            line: header.0 + 1,
            reason: format!("header must be `{expected}`, got `{}`", header.1.trim()),
        });
    }
    let mut tasks = Vec::new();
    for (k, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let err = |reason: String| ScenarioError::Csv {
            line: k + 1,
            reason,
        };
        if fields.len() != 8 {
            return Err(err(format!("expected 8 fields, got {}", fields.len())));
        }
        let mut numbers = [0.0; 6];
        for (n, (name, text)) in numbers.iter_mut().zip(
            [
                "start_x",
                "start_y",
                "start_yaw",
                "goal_x",
                "goal_y",
                "goal_yaw",
            ]
            .iter()
            .zip(&fields[2..]),
        ) {
            *n = text
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| err(format!("`{name}` must be a finite number, got `{text}`")))?;
        }
        if fields[0].is_empty() {
            return Err(err("empty map name".into()));
        }
        tasks.push(Task {
            map: fields[0].to_owned(),
            test: fields[1].to_owned(),
            start: pose(numbers[0], numbers[1], numbers[2]),
            goal: pose(numbers[3], numbers[4], numbers[5]),
        });
    }
    Ok(tasks)
}

/// The MRPB tasks of every map.
pub fn mrpb_tasks() -> Result<Vec<Task>, ScenarioError> {
    parse_tasks(MRPB_TASKS_CSV)
}

/// The MRPB tasks of map `map`; an error if it has none.
pub fn mrpb_tasks_for(map: &str) -> Result<Vec<Task>, ScenarioError> {
    let tasks: Vec<Task> = mrpb_tasks()?.into_iter().filter(|t| t.map == map).collect();
    if tasks.is_empty() {
        return Err(ScenarioError::NoTasks(map.to_owned()));
    }
    Ok(tasks)
}

/// How long a task may take (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimeoutRule {
    /// The shortest timeout, s. Default 60.
    pub min: f64,
    /// Times the full-speed travel time along the global path. Default 4.
    pub factor: f64,
}

impl Default for TimeoutRule {
    fn default() -> TimeoutRule {
        TimeoutRule {
            min: 60.0,
            factor: 4.0,
        }
    }
}

impl TimeoutRule {
    /// The timeout of a task whose global path is `path_length` metres, for a robot of top
    /// speed `v_max`: `max(min, factor × path_length / v_max)`.
    pub fn timeout(&self, path_length: f64, v_max: f64) -> f64 {
        self.min.max(self.factor * path_length / v_max)
    }
}

/// A task ready to run: its global path and its timeout.
#[derive(Debug, Clone, PartialEq)]
pub struct PreparedTask {
    /// The task.
    pub task: Task,
    /// Its A* path, start to goal.
    pub path: GlobalPath,
    /// Simulated seconds the robot has to reach the goal.
    pub timeout: f64,
}

/// The cells random tasks are drawn from.
#[derive(Debug, Clone)]
struct Cells {
    traversable: Vec<usize>,
    labels: Vec<u32>,
}

/// Prepares tasks on one map: plans their global paths (one A* whose buffers are reused)
/// and sets their timeouts.
#[derive(Debug, Clone)]
pub struct TaskPlanner<'a> {
    map: &'a SimMap,
    astar: PathPlanner<'a>,
    limits: RobotLimits,
    rule: TimeoutRule,
    /// Traversable cells and the component label of every cell, computed on the first
    /// random task.
    cells: Option<Cells>,
}

impl<'a> TaskPlanner<'a> {
    /// A task planner for a robot with `limits` on `map`, with the default A* settings and
    /// timeout rule.
    pub fn new(map: &'a SimMap, limits: RobotLimits) -> Result<TaskPlanner<'a>, ScenarioError> {
        TaskPlanner::with(map, limits, AStarConfig::default(), TimeoutRule::default())
    }

    /// A task planner with the given A* settings and timeout rule.
    pub fn with(
        map: &'a SimMap,
        limits: RobotLimits,
        astar: AStarConfig,
        rule: TimeoutRule,
    ) -> Result<TaskPlanner<'a>, ScenarioError> {
        limits.validate()?;
        let astar =
            PathPlanner::new(map.field(), limits.radius, astar).map_err(ScenarioError::AStar)?;
        Ok(TaskPlanner {
            map,
            astar,
            limits,
            rule,
            cells: None,
        })
    }

    /// The map the tasks are on.
    pub fn map(&self) -> &'a SimMap {
        self.map
    }

    /// Plans the task's global path and sets its timeout.
    pub fn prepare(&mut self, task: &Task) -> Result<PreparedTask, ScenarioError> {
        if task.map != self.map.name() {
            return Err(ScenarioError::WrongMap {
                map: task.map.clone(),
                test: task.test.clone(),
                given: self.map.name().to_owned(),
            });
        }
        let path = self
            .astar
            .plan(position(&task.start), position(&task.goal))
            .map_err(|source| ScenarioError::Path {
                map: task.map.clone(),
                test: task.test.clone(),
                source,
            })?;
        let timeout = self.rule.timeout(path.length(), self.limits.v_max);
        Ok(PreparedTask {
            task: task.clone(),
            path,
            timeout,
        })
    }

    /// A random reachable task, its start and goal at least `min_distance` metres apart (in
    /// a straight line), named `random-{index}`: a start drawn uniformly among the
    /// traversable cells, a goal uniformly among the cells reachable from it that are far
    /// enough (by rejection: 1000 draws at most), both headings uniform. Gives up after 100
    /// starts.
    pub fn random(
        &mut self,
        rng: &mut StdRng,
        min_distance: f64,
        index: usize,
    ) -> Result<PreparedTask, ScenarioError> {
        const STARTS: usize = 100;
        const GOALS: usize = 1000;
        let cells = match self.cells.take() {
            Some(c) => c,
            None => Cells {
                traversable: self.astar.traversable_cells(),
                labels: self.astar.component_labels(),
            },
        };
        let geometry = self.map.grid().geometry;
        let width = self.astar.width();
        let centre = |k: usize| geometry.cell_centre((k % width) as u32, (k / width) as u32);
        let mut found = None;
        if !cells.traversable.is_empty() {
            let pick =
                |rng: &mut StdRng| cells.traversable[rng.gen_range(0..cells.traversable.len())];
            'starts: for _ in 0..STARTS {
                let start = pick(rng);
                let s = centre(start);
                for _ in 0..GOALS {
                    let goal = pick(rng);
                    let g = centre(goal);
                    if cells.labels[goal] == cells.labels[start] && (g - s).norm() >= min_distance {
                        found = Some((s, g));
                        break 'starts;
                    }
                }
            }
        }
        self.cells = Some(cells);
        let Some((s, g)) = found else {
            return Err(ScenarioError::NoRandomTask {
                map: self.map.name().to_owned(),
                min_distance,
                attempts: STARTS,
            });
        };
        let mut yaw = || rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI);
        let task = Task {
            map: self.map.name().to_owned(),
            test: format!("random-{index}"),
            start: pose(s.x, s.y, yaw()),
            goal: pose(g.x, g.y, yaw()),
        };
        self.prepare(&task)
    }

    /// `count` random tasks (see [`random`](Self::random)) from a generator seeded with
    /// `seed`, starts and goals at least 5 m apart: the same seed gives the same tasks.
    pub fn random_tasks(
        &mut self,
        count: usize,
        seed: u64,
    ) -> Result<Vec<PreparedTask>, ScenarioError> {
        let mut rng = StdRng::seed_from_u64(seed);
        (0..count)
            .map(|k| self.random(&mut rng, 5.0, k + 1))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maps::builtin_names;

    #[test]
    fn the_embedded_list_has_the_mrpb_tasks() {
        let tasks = mrpb_tasks().unwrap();
        assert_eq!(tasks.len(), 25);
        let office = mrpb_tasks_for("office02").unwrap();
        assert_eq!(office.len(), 3);
        assert_eq!(office[0].start, pose(-12.547, 8.542, 0.0));
        for t in &tasks {
            assert!(builtin_names().any(|n| n == t.map), "{}", t.map);
        }
        assert_eq!(
            mrpb_tasks_for("empty_world").unwrap_err().to_string(),
            "no MRPB task for map `empty_world`"
        );
    }

    #[test]
    fn bad_csv_lines_are_errors_with_their_line() {
        let header = "map,test,start_x,start_y,start_yaw,goal_x,goal_y,goal_yaw\n";
        let e = parse_tasks(&format!("{header}maze,1,1,2,3,4,5\n")).unwrap_err();
        assert_eq!(e.to_string(), "tasks CSV line 2: expected 8 fields, got 7");
        let e = parse_tasks(&format!("{header}\nmaze,1,1,2,x,4,5,6\n")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "tasks CSV line 3: `start_yaw` must be a finite number, got `x`"
        );
        let e = parse_tasks("a,b\n").unwrap_err();
        assert!(
            e.to_string()
                .starts_with("tasks CSV line 1: header must be"),
            "{e}"
        );
        assert!(parse_tasks("").is_err());
        assert_eq!(parse_tasks(header).unwrap(), vec![]);
    }

    #[test]
    fn timeout_rule_by_hand() {
        let r = TimeoutRule::default();
        assert_eq!(r.timeout(5.0, 0.5), 60.0);
        assert_eq!(r.timeout(30.0, 0.5), 240.0);
    }

    #[test]
    fn blocked_tasks_are_error_values() {
        let map = SimMap::builtin("office02").unwrap();
        let mut planner = TaskPlanner::new(&map, RobotLimits::default()).unwrap();
        let mut task = mrpb_tasks_for("office02").unwrap().remove(0);
        task.goal.translation.x = 1000.0;
        let e = planner.prepare(&task).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("task office02/1: goal (1000.000, 1.702) is outside the map"),
            "{e}"
        );
        let other = mrpb_tasks_for("maze").unwrap().remove(0);
        assert!(matches!(
            planner.prepare(&other),
            Err(ScenarioError::WrongMap { .. })
        ));
    }

    #[test]
    fn random_tasks_are_reachable_and_repeatable() {
        let map = SimMap::builtin("maze").unwrap();
        let mut planner = TaskPlanner::new(&map, RobotLimits::default()).unwrap();
        let a = planner.random_tasks(4, 11).unwrap();
        let b = planner.random_tasks(4, 11).unwrap();
        assert_eq!(a, b);
        let c = planner.random_tasks(4, 12).unwrap();
        assert_ne!(a, c);
        for t in &a {
            let (s, g) = (position(&t.task.start), position(&t.task.goal));
            assert!((s - g).norm() >= 5.0);
            assert!(map.clearance(s) >= 0.3 && map.clearance(g) >= 0.3);
            assert!(t.path.length() >= 5.0);
            assert_eq!(t.path.start(), s);
        }
        assert_eq!(a[2].task.test, "random-3");
    }

    #[test]
    fn a_map_too_tight_for_the_robot_has_no_random_task() {
        let map = crate::testutil::open_room(2.0);
        let limits = RobotLimits {
            radius: 2.0,
            ..RobotLimits::default()
        };
        let mut planner = TaskPlanner::new(&map, limits).unwrap();
        let e = planner.random_tasks(1, 1).unwrap_err();
        assert!(matches!(e, ScenarioError::NoRandomTask { .. }), "{e}");
    }
}
