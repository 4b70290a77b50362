//! People: moving obstacles that walk among the map's obstacles, absent from the map the
//! robot is given, present to its laser (and so to its local costmap).
//!
//! Each person is a disc (radius 0.25 m by default). It walks in a straight line at its own
//! speed (drawn in 0.5 to 1.2 m/s) to a waypoint drawn at random 1 to 6 m away, in free
//! space and in sight (the whole leg keeps the person's radius plus 0.1 m from the walls),
//! pauses there 0.5 to 3 s, and draws the next one. People give way: a person stops while
//! another person, or the robot, stands less than 0.5 m beyond touching distance ahead of it
//! (within 60° of its heading); after 2 s of waiting it gives up that waypoint and draws
//! another, so that two people face to face do not wait forever.
//!
//! Everything random comes from the crowd's own generator, seeded: the same seed gives the
//! same walks for the same robot trajectory.
//!
//! The robot's people tracker ([`Crowd::tracked`], [`people_message`]) gives the true
//! positions of the people and, as velocities, their displacements over the crowd's last
//! step divided by its duration (see [`Crowd::tracked`]), as `people_msgs/msg/People` in
//! the map frame.
//!
//! ```
//! use fleet_core::geometry::Point2;
//! use fleet_sim::maps::SimMap;
//! use fleet_sim::people::{Crowd, PeopleConfig};
//!
//! let map = SimMap::builtin("office02")?;
//! let config = PeopleConfig { count: 4, ..PeopleConfig::default() };
//! let mut crowd = Crowd::new(&map, config, 7, &[Point2::new(-12.5, 8.5)]);
//! assert_eq!(crowd.people().len(), 4);
//! for _ in 0..500 {
//!     crowd.step(&map, 0.02, None);
//! }
//! // Nobody walked into a wall.
//! assert!(crowd.people().iter().all(|p| map.clearance(p.position) >= config.radius));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use fleet_core::geometry::{Point2, Vector2};
use fleet_proto::ros;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::maps::SimMap;

/// How people look and walk.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeopleConfig {
    /// How many people walk on the map.
    pub count: usize,
    /// A person's radius, m.
    pub radius: f64,
    /// Walking speeds are drawn uniformly in `[speed_min, speed_max]`, m/s.
    pub speed_min: f64,
    pub speed_max: f64,
    /// Pauses at waypoints are drawn uniformly in `[pause_min, pause_max]`, s.
    pub pause_min: f64,
    pub pause_max: f64,
    /// Nobody starts closer than this to the points kept clear (the robot's start), m.
    pub keep_clear: f64,
}

impl Default for PeopleConfig {
    fn default() -> PeopleConfig {
        PeopleConfig {
            count: 0,
            radius: 0.25,
            speed_min: 0.5,
            speed_max: 1.2,
            pause_min: 0.5,
            pause_max: 3.0,
            keep_clear: 1.5,
        }
    }
}

/// One person.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Person {
    /// Where the person stands, map frame.
    pub position: Point2<f64>,
    /// Where it walks to.
    pub target: Point2<f64>,
    /// Its walking speed, m/s.
    pub speed: f64,
    /// Seconds of pause left (0: walking).
    pub pause: f64,
    /// Seconds spent waiting for someone to pass.
    pub waiting: f64,
}

/// One person as the robot's people tracker gives it, in the map frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackedPerson {
    /// Where the person stands, m.
    pub position: Point2<f64>,
    /// Its velocity by the tracker's rule (see [`Crowd::tracked`]), m/s.
    pub velocity: Vector2<f64>,
}

/// How often the robot's people tracker reports, Hz of the simulated clock.
pub const TRACKER_RATE: f64 = 10.0;

/// The frame the people tracker reports in.
pub const TRACKER_FRAME: &str = "map";

/// The people of one map (see the module docs).
#[derive(Debug, Clone)]
pub struct Crowd {
    config: PeopleConfig,
    people: Vec<Person>,
    rng: StdRng,
    /// Everyone's position before the last step (empty before the first step).
    before: Vec<Point2<f64>>,
    /// The duration of the last step, s (0 before the first step).
    last_dt: f64,
}

/// Clearance from walls a person keeps on its way, beyond its radius, m.
const MARGIN: f64 = 0.1;
/// Free space ahead a person wants before it walks on, beyond touching distance, m.
const GIVE_WAY: f64 = 0.5;
/// Longest wait before a person gives up its waypoint, s.
const PATIENCE: f64 = 2.0;
/// Attempts at drawing a spawn point or a waypoint.
const ATTEMPTS: usize = 40;

impl Crowd {
    /// `config.count` people placed at random free points of `map` (at least `keep_clear`
    /// from each of `keep_clear` points and from each other), from `seed`. On a map with too
    /// little free space there may be fewer.
    pub fn new(map: &SimMap, config: PeopleConfig, seed: u64, keep_clear: &[Point2<f64>]) -> Crowd {
        let mut crowd = Crowd {
            config,
            people: Vec::with_capacity(config.count),
            rng: StdRng::seed_from_u64(seed),
            before: Vec::new(),
            last_dt: 0.0,
        };
        let g = map.grid().geometry;
        let (w, h) = (
            g.width as f64 * g.resolution,
            g.height as f64 * g.resolution,
        );
        for _ in 0..config.count {
            for _ in 0..ATTEMPTS * 25 {
                let local = Point2::new(crowd.rng.gen::<f64>() * w, crowd.rng.gen::<f64>() * h);
                let p = g.origin * local;
                let free = map.clearance(p) >= config.radius + MARGIN
                    && keep_clear
                        .iter()
                        .all(|k| (k - p).norm() >= config.keep_clear)
                    && crowd
                        .people
                        .iter()
                        .all(|o| (o.position - p).norm() >= 2.0 * config.radius + GIVE_WAY);
                if free {
                    let speed = crowd.rng.gen_range(config.speed_min..=config.speed_max);
                    crowd.people.push(Person {
                        position: p,
                        target: p,
                        speed,
                        pause: 0.0,
                        waiting: 0.0,
                    });
                    break;
                }
            }
        }
        crowd
    }

    /// The settings.
    pub fn config(&self) -> &PeopleConfig {
        &self.config
    }

    /// The people.
    pub fn people(&self) -> &[Person] {
        &self.people
    }

    /// The people as discs (centre, radius).
    pub fn discs(&self) -> impl Iterator<Item = (Point2<f64>, f64)> + '_ {
        self.people.iter().map(|p| (p.position, self.config.radius))
    }

    /// The people as the robot's people tracker gives them, by index (the `k`-th is
    /// `person_<k>` in [`people_message`]): each one's true position and, the walking model
    /// having no velocity of its own to state (people stop to give way, pause at waypoints
    /// and stop short on reaching one), **the tracker's stated rule** for its velocity: the
    /// displacement over the crowd's last [`step`](Self::step) divided by that step's
    /// duration, `(p(t) - p(t - dt)) / dt`, with `p(t)` the position now and `dt` the last
    /// step's; zero for everyone before the first step.
    pub fn tracked(&self) -> Vec<TrackedPerson> {
        self.people
            .iter()
            .enumerate()
            .map(|(k, p)| {
                let velocity = match self.before.get(k) {
                    Some(b) if self.last_dt > 0.0 => (p.position - b) / self.last_dt,
                    _ => Vector2::zeros(),
                };
                TrackedPerson {
                    position: p.position,
                    velocity,
                }
            })
            .collect()
    }

    /// The distance from `p` to the closest person's edge (infinite without people).
    pub fn clearance(&self, p: Point2<f64>) -> f64 {
        self.people
            .iter()
            .map(|o| (o.position - p).norm() - self.config.radius)
            .fold(f64::INFINITY, f64::min)
    }

    /// Moves everyone on by `dt` seconds; `robot` is the robot's disc (centre, radius), which
    /// people give way to as to each other.
    pub fn step(&mut self, map: &SimMap, dt: f64, robot: Option<(Point2<f64>, f64)>) {
        self.before.clear();
        self.before.extend(self.people.iter().map(|p| p.position));
        self.last_dt = dt;
        let r = self.config.radius;
        for k in 0..self.people.len() {
            let me = self.people[k];
            if me.pause > 0.0 {
                self.people[k].pause = (me.pause - dt).max(0.0);
                continue;
            }
            let to = me.target - me.position;
            let left = to.norm();
            if left < 1e-9 {
                self.next_waypoint(map, k);
                continue;
            }
            let heading = to / left;
            let ahead = |c: Point2<f64>, other: f64| {
                let d = c - me.position;
                let n = d.norm();
                n < r + other + GIVE_WAY && d.dot(&heading) > 0.5 * n
            };
            let blocked = self
                .people
                .iter()
                .enumerate()
                .any(|(j, o)| j != k && ahead(o.position, r))
                || robot.is_some_and(|(c, rr)| ahead(c, rr));
            let p = &mut self.people[k];
            if blocked {
                p.waiting += dt;
                if p.waiting > PATIENCE {
                    p.waiting = 0.0;
                    p.target = p.position;
                }
                continue;
            }
            p.waiting = 0.0;
            let step = me.speed * dt;
            if step >= left {
                p.position = me.target;
                p.pause = self
                    .rng
                    .gen_range(self.config.pause_min..=self.config.pause_max);
            } else {
                p.position = me.position + heading * step;
            }
        }
    }

    /// Draws person `k`'s next waypoint: 1 to 6 m away, free and in sight; if none is found it
    /// pauses and tries again after.
    fn next_waypoint(&mut self, map: &SimMap, k: usize) {
        let from = self.people[k].position;
        let keep = self.config.radius + MARGIN;
        for _ in 0..ATTEMPTS {
            let a = self.rng.gen::<f64>() * std::f64::consts::TAU;
            let d = self.rng.gen_range(1.0..6.0);
            let to = from + Vector2::new(a.cos(), a.sin()) * d;
            if in_sight(map, from, to, keep) {
                self.people[k].target = to;
                self.people[k].speed = self
                    .rng
                    .gen_range(self.config.speed_min..=self.config.speed_max);
                return;
            }
        }
        self.people[k].pause = self.config.pause_min;
    }
}

/// The `people_msgs/msg/People` message of the tracker's people (see [`Crowd::tracked`]),
/// stamped `stamp`, in [`TRACKER_FRAME`]: the `k`-th is `person_<k>`, at `z = 0`, with
/// reliability 1 and no tags.
pub fn people_message(tracked: &[TrackedPerson], stamp: f64) -> ros::People {
    ros::People {
        header: ros::Header::at(stamp, TRACKER_FRAME),
        people: tracked
            .iter()
            .enumerate()
            .map(|(k, p)| ros::Person {
                name: format!("person_{k}"),
                position: ros::Point {
                    x: p.position.x,
                    y: p.position.y,
                    z: 0.0,
                },
                velocity: ros::Point {
                    x: p.velocity.x,
                    y: p.velocity.y,
                    z: 0.0,
                },
                reliability: 1.0,
                tagnames: Vec::new(),
                tags: Vec::new(),
            })
            .collect(),
    }
}

/// Whether the whole segment from `a` to `b` keeps `keep` metres from the map's obstacles
/// (checked every half cell).
fn in_sight(map: &SimMap, a: Point2<f64>, b: Point2<f64>, keep: f64) -> bool {
    let step = 0.5 * map.grid().geometry.resolution;
    let n = ((b - a).norm() / step).ceil().max(1.0) as usize;
    (0..=n).all(|i| map.clearance(a + (b - a) * (i as f64 / n as f64)) >= keep)
}

#[cfg(test)]
mod tests {
    use super::*;
    use fleet_core::geometry::Point2;

    fn crowd(count: usize, seed: u64) -> (SimMap, Crowd) {
        let map = crate::testutil::open_room(12.0);
        let config = PeopleConfig {
            count,
            ..PeopleConfig::default()
        };
        let c = Crowd::new(&map, config, seed, &[Point2::origin()]);
        (map, c)
    }

    #[test]
    fn people_walk_at_their_speed_and_keep_off_the_walls() {
        let (map, mut c) = crowd(4, 3);
        assert_eq!(c.people().len(), 4);
        for p in c.people() {
            assert!(p.position.coords.norm() >= 1.5, "kept clear of the start");
        }
        let mut moved = 0.0;
        for _ in 0..3000 {
            let before: Vec<Point2<f64>> = c.people().iter().map(|p| p.position).collect();
            c.step(&map, 0.02, None);
            for (p, b) in c.people().iter().zip(&before) {
                let d = (p.position - b).norm();
                assert!(d <= 1.2 * 0.02 + 1e-12, "faster than 1.2 m/s: {d}");
                moved += d;
                assert!(map.clearance(p.position) >= 0.25, "{p:?}");
            }
        }
        // 60 s of four people walking most of the time.
        assert!(moved > 40.0, "{moved}");
    }

    #[test]
    fn people_give_way_to_each_other_and_to_the_robot() {
        let (map, mut c) = crowd(6, 11);
        let robot = (Point2::new(0.0, 0.0), 0.25);
        for _ in 0..5000 {
            c.step(&map, 0.02, Some(robot));
            let ps = c.people();
            for (i, a) in ps.iter().enumerate() {
                assert!(
                    (a.position - robot.0).norm() >= 0.5 - 1e-9,
                    "walked into the robot"
                );
                for b in &ps[i + 1..] {
                    assert!(
                        (a.position - b.position).norm() >= 0.5 - 1e-9,
                        "{a:?} {b:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_tracker_states_the_last_steps_displacement_over_its_duration() {
        let (map, mut c) = crowd(4, 3);
        assert!(c.tracked().iter().all(|p| p.velocity == Vector2::zeros()));
        let mut walked = false;
        for _ in 0..200 {
            let before: Vec<Point2<f64>> = c.people().iter().map(|p| p.position).collect();
            c.step(&map, 0.02, None);
            for ((t, p), b) in c.tracked().iter().zip(c.people()).zip(&before) {
                assert_eq!(t.position, p.position);
                assert!((t.velocity - (p.position - b) / 0.02).norm() < 1e-12);
                assert!(t.velocity.norm() <= 1.2 + 1e-9, "faster than 1.2 m/s");
                walked |= t.velocity.norm() > 0.1;
            }
        }
        assert!(walked);
        let tracked = c.tracked();
        let msg = people_message(&tracked, 4.25);
        assert_eq!(msg.header.frame_id, "map");
        assert_eq!(msg.header.stamp, ros::Time::from_seconds(4.25));
        assert_eq!(msg.people.len(), 4);
        for (k, (m, t)) in msg.people.iter().zip(&tracked).enumerate() {
            assert_eq!(m.name, format!("person_{k}"));
            assert_eq!((m.position.x, m.position.y), (t.position.x, t.position.y));
            assert_eq!((m.velocity.x, m.velocity.y), (t.velocity.x, t.velocity.y));
            assert_eq!((m.position.z, m.velocity.z, m.reliability), (0.0, 0.0, 1.0));
            assert!(m.tagnames.is_empty() && m.tags.is_empty());
        }
    }

    #[test]
    fn same_seed_same_walks() {
        let run = |seed| {
            let (map, mut c) = crowd(3, seed);
            (0..1000).for_each(|_| c.step(&map, 0.02, None));
            c.people().to_vec()
        };
        assert_eq!(run(5), run(5));
        assert_ne!(run(5), run(6));
    }
}
