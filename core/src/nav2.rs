//! nav2's navigation actions as the agent follows them: which goal of `navigate_to_pose` or
//! `navigate_through_poses` is executing, and when and how it ends, from the action's status
//! topic (`<action>/_action/status`, `action_msgs/msg/GoalStatusArray`). Sans-IO: fed
//! decoded status arrays, it answers with the goals that began and ended.
//!
//! An action server publishes its status array on every change, and the array repeats every
//! goal it still remembers (nav2 keeps finished goals for its result timeout, 15 minutes by
//! default). So a goal is followed once: a goal id already seen never begins another run,
//! whatever its state in a later array, and a goal first seen in a terminal state never
//! begins one. The ids seen are remembered in a bounded window ([`MAX_GOALS_REMEMBERED`], the
//! oldest forgotten first), and at most [`MAX_STATUSES`] entries of one array are read: an
//! array is the robot's word, and its length is not a loop bound to trust.
//!
//! One goal executes at a time (bt_navigator runs one behaviour tree): a new goal that
//! becomes ACCEPTED or EXECUTING while one is followed ends that one, `preempted`, as nav2's
//! own preemption does.

use std::collections::{HashSet, VecDeque};

use fleet_proto::ros::{goal_status, GoalStatus};
use serde::{Deserialize, Serialize};

/// Goal ids remembered, at most.
pub const MAX_GOALS_REMEMBERED: usize = 1024;

/// Entries of one status array read, at most.
pub const MAX_STATUSES: usize = 256;

/// nav2's navigation actions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Nav2Action {
    /// `navigate_to_pose` (`goToPose`, and each waypoint of `followWaypoints`).
    NavigateToPose,
    /// `navigate_through_poses` (`goThroughPoses`).
    NavigateThroughPoses,
}

impl Nav2Action {
    pub const ALL: [Nav2Action; 2] = [Nav2Action::NavigateToPose, Nav2Action::NavigateThroughPoses];

    /// The action's name, as bt_navigator serves it and as reports write it.
    pub fn name(self) -> &'static str {
        match self {
            Nav2Action::NavigateToPose => "navigate_to_pose",
            Nav2Action::NavigateThroughPoses => "navigate_through_poses",
        }
    }
}

/// A goal's id (`unique_identifier_msgs/UUID`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct GoalId(pub [u8; 16]);

impl std::fmt::Display for GoalId {
    /// `8-4-4-4-12` lowercase hexadecimal digits, as `uuid` writes them.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (i, b) in self.0.iter().enumerate() {
            if matches!(i, 4 | 6 | 8 | 10) {
                f.write_str("-")?;
            }
            write!(f, "{b:02x}")?;
        }
        Ok(())
    }
}

/// How a followed goal ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GoalEnd {
    /// SUCCEEDED.
    Succeeded,
    /// ABORTED: nav2 gave up (no plan, the controller failing, recoveries exhausted).
    Aborted,
    /// CANCELED: a client canceled it.
    Canceled,
    /// A new goal replaced it before it ended.
    Preempted,
}

impl GoalEnd {
    /// The name reports give it (`nav2.status`).
    pub fn name(self) -> &'static str {
        match self {
            GoalEnd::Succeeded => "succeeded",
            GoalEnd::Aborted => "aborted",
            GoalEnd::Canceled => "canceled",
            GoalEnd::Preempted => "preempted",
        }
    }

    /// nav2's own wording, for the report's `reason`.
    pub fn reason(self, action: Nav2Action) -> String {
        let a = action.name();
        match self {
            GoalEnd::Succeeded => format!("nav2's {a} goal SUCCEEDED"),
            GoalEnd::Aborted => format!("nav2's {a} goal was ABORTED"),
            GoalEnd::Canceled => format!("nav2's {a} goal was CANCELED"),
            GoalEnd::Preempted => format!("nav2's {a} goal was preempted by a new goal"),
        }
    }

    fn of_status(status: i8) -> Option<GoalEnd> {
        match status {
            goal_status::SUCCEEDED => Some(GoalEnd::Succeeded),
            goal_status::ABORTED => Some(GoalEnd::Aborted),
            goal_status::CANCELED => Some(GoalEnd::Canceled),
            _ => None,
        }
    }
}

/// A goal that is followed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FollowedGoal {
    pub action: Nav2Action,
    pub id: GoalId,
    /// When the action server accepted it (`GoalInfo.stamp`), on the robot's clock.
    pub accepted_at: f64,
}

/// What a status array changed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GoalChange {
    /// The followed goal ended.
    Ended(FollowedGoal, GoalEnd),
    /// A new goal is followed (after the one before ended, [`GoalChange::Ended`] first).
    Began(FollowedGoal),
}

/// The goals of nav2's actions, followed one at a time.
#[derive(Debug, Clone, Default)]
pub struct GoalFollower {
    seen: HashSet<GoalId>,
    order: VecDeque<GoalId>,
    current: Option<FollowedGoal>,
    /// Status entries beyond [`MAX_STATUSES`] in one array, not read.
    ignored: u64,
}

impl GoalFollower {
    pub fn new() -> GoalFollower {
        GoalFollower::default()
    }

    /// The goal followed now, if any.
    pub fn current(&self) -> Option<&FollowedGoal> {
        self.current.as_ref()
    }

    /// Status entries not read because an array was longer than [`MAX_STATUSES`].
    pub fn ignored(&self) -> u64 {
        self.ignored
    }

    /// Stops following the current goal (its run ended otherwise: a clock reset, a timeout).
    /// Its id stays seen: it never begins another run.
    pub fn forget_current(&mut self) {
        self.current = None;
    }

    /// Follows `goal` (a goal adopted from outside, such as a checkpoint), marking it seen.
    pub fn follow(&mut self, goal: FollowedGoal) {
        self.remember(goal.id);
        self.current = Some(goal);
    }

    fn remember(&mut self, id: GoalId) -> bool {
        if !self.seen.insert(id) {
            return false;
        }
        self.order.push_back(id);
        while self.order.len() > MAX_GOALS_REMEMBERED {
            if let Some(old) = self.order.pop_front() {
                self.seen.remove(&old);
            }
        }
        true
    }

    /// Reads one status array of `action`; returns what changed, in order. Stamps that are
    /// not finite are refused by the caller before.
    pub fn status(&mut self, action: Nav2Action, list: &[GoalStatus]) -> Vec<GoalChange> {
        let mut changes = Vec::new();
        if list.len() > MAX_STATUSES {
            self.ignored += (list.len() - MAX_STATUSES) as u64;
        }
        let list = &list[..list.len().min(MAX_STATUSES)];
        // The followed goal's own end first.
        if let Some(current) = self.current.filter(|c| c.action == action) {
            let ended = list
                .iter()
                .filter(|s| GoalId(s.goal_info.goal_id) == current.id)
                .find_map(|s| GoalEnd::of_status(s.status));
            if let Some(end) = ended {
                self.current = None;
                changes.push(GoalChange::Ended(current, end));
            }
        }
        // New goals: the latest accepted one that is active is followed; the others were
        // preempted before the agent saw them run, and every new id is seen from now on.
        let mut newest: Option<FollowedGoal> = None;
        for s in list {
            let id = GoalId(s.goal_info.goal_id);
            if !self.remember(id) {
                continue;
            }
            if matches!(s.status, goal_status::ACCEPTED | goal_status::EXECUTING) {
                let goal = FollowedGoal {
                    action,
                    id,
                    accepted_at: s.goal_info.stamp.seconds(),
                };
                if newest.is_none_or(|n| goal.accepted_at >= n.accepted_at) {
                    newest = Some(goal);
                }
            }
        }
        if let Some(goal) = newest {
            if let Some(before) = self.current.take() {
                changes.push(GoalChange::Ended(before, GoalEnd::Preempted));
            }
            self.current = Some(goal);
            changes.push(GoalChange::Began(goal));
        }
        changes
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fleet_proto::ros::{GoalInfo, Time};

    fn st(id: u8, at: i32, status: i8) -> GoalStatus {
        GoalStatus {
            goal_info: GoalInfo {
                goal_id: [id; 16],
                stamp: Time {
                    sec: at,
                    nanosec: 0,
                },
            },
            status,
        }
    }

    const TO_POSE: Nav2Action = Nav2Action::NavigateToPose;

    #[test]
    fn goal_ids_print_as_uuids() {
        let mut bytes = [0u8; 16];
        for (i, b) in bytes.iter_mut().enumerate() {
            *b = (i * 17) as u8;
        }
        assert_eq!(
            GoalId(bytes).to_string(),
            "00112233-4455-6677-8899-aabbccddeeff"
        );
    }

    #[test]
    fn a_goal_is_followed_from_accepted_to_its_terminal_status_once() {
        let mut f = GoalFollower::new();
        let began = f.status(TO_POSE, &[st(1, 10, goal_status::ACCEPTED)]);
        let goal = FollowedGoal {
            action: TO_POSE,
            id: GoalId([1; 16]),
            accepted_at: 10.0,
        };
        assert_eq!(began, [GoalChange::Began(goal)]);
        // EXECUTING is the same goal.
        assert!(f
            .status(TO_POSE, &[st(1, 10, goal_status::EXECUTING)])
            .is_empty());
        // The other action's array says nothing of it.
        assert!(f
            .status(
                Nav2Action::NavigateThroughPoses,
                &[st(1, 10, goal_status::SUCCEEDED)]
            )
            .is_empty());
        let ended = f.status(TO_POSE, &[st(1, 10, goal_status::SUCCEEDED)]);
        assert_eq!(ended, [GoalChange::Ended(goal, GoalEnd::Succeeded)]);
        assert!(f.current().is_none());
        // Repeated in later arrays, beside a goal first seen terminal: nothing.
        for _ in 0..3 {
            let later = [
                st(1, 10, goal_status::SUCCEEDED),
                st(2, 20, goal_status::ABORTED),
            ];
            assert!(f.status(TO_POSE, &later).is_empty());
        }
        // A seen goal that a (forged or confused) array calls executing again: nothing.
        assert!(f
            .status(TO_POSE, &[st(1, 10, goal_status::EXECUTING)])
            .is_empty());
    }

    #[test]
    fn a_new_goal_preempts_the_one_followed() {
        let mut f = GoalFollower::new();
        f.status(TO_POSE, &[st(1, 10, goal_status::EXECUTING)]);
        let changes = f.status(
            TO_POSE,
            &[
                st(1, 10, goal_status::EXECUTING),
                st(2, 15, goal_status::ACCEPTED),
            ],
        );
        assert_eq!(changes.len(), 2);
        assert!(matches!(
            changes[0],
            GoalChange::Ended(g, GoalEnd::Preempted) if g.id == GoalId([1; 16])
        ));
        assert!(matches!(changes[1], GoalChange::Began(g) if g.id == GoalId([2; 16])));
        // nav2 then aborts the old one: already ended, nothing more.
        let later = [
            st(1, 10, goal_status::ABORTED),
            st(2, 15, goal_status::EXECUTING),
        ];
        assert!(f.status(TO_POSE, &later).is_empty());
        // Two new active goals in one array: the later accepted is followed.
        let changes = f.status(
            TO_POSE,
            &[
                st(3, 30, goal_status::ACCEPTED),
                st(4, 31, goal_status::EXECUTING),
                st(5, 29, goal_status::ACCEPTED),
            ],
        );
        assert!(matches!(changes.last(), Some(GoalChange::Began(g)) if g.id == GoalId([4; 16])));
        // Canceled and aborted are their own ends.
        let c = f.status(TO_POSE, &[st(4, 31, goal_status::CANCELED)]);
        assert!(matches!(c[..], [GoalChange::Ended(_, GoalEnd::Canceled)]));
    }

    #[test]
    fn memory_and_arrays_are_bounded() {
        let mut f = GoalFollower::new();
        let many: Vec<GoalStatus> = (0..MAX_STATUSES + 10)
            .map(|i| GoalStatus {
                goal_info: GoalInfo {
                    goal_id: (i as u128).to_le_bytes(),
                    stamp: Time::default(),
                },
                status: goal_status::SUCCEEDED,
            })
            .collect();
        assert!(f.status(TO_POSE, &many).is_empty());
        assert_eq!(f.ignored(), 10);
        for round in 0..8u128 {
            let list: Vec<GoalStatus> = (0..MAX_STATUSES as u128)
                .map(|i| GoalStatus {
                    goal_info: GoalInfo {
                        goal_id: (1_000_000 + round * 1000 + i).to_le_bytes(),
                        stamp: Time::default(),
                    },
                    status: goal_status::ABORTED,
                })
                .collect();
            f.status(TO_POSE, &list);
        }
        assert!(f.seen.len() <= MAX_GOALS_REMEMBERED);
        assert_eq!(f.seen.len(), f.order.len());
    }
}
