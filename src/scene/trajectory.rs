//! Evaluation trajectories: a hand-held-like camera wandering over the
//! table. Waypoints visit the cells of a `cells x cells` grid over the map
//! pass after pass, each pass in a random, mostly-neighbouring order (so
//! the camera sweeps the whole map rather than jumping across it), with a
//! random look-at point in each cell, a random height and tilt, and a
//! heading that drifts by at most `yaw_step_deg` per waypoint. Frames
//! between waypoints follow a Catmull-Rom spline (C1-smooth).
//!
//! Everything derives from the scene seed through one sequential stream, so
//! frame i is the same whatever the total number of frames.

use glam::{DVec2, dvec2, dvec3};

use super::TrajectoryConfig;
use super::{MapArea, Scene, look_at_pose};
use crate::geometry::Pose;
use crate::random::Rng;

#[derive(Clone, Copy, Debug, PartialEq)]
struct Waypoint {
    target: DVec2,
    height: f64,
    tilt: f64,
    yaw: f64,
}

/// A lazily extended evaluation trajectory.
#[derive(Clone, Debug)]
pub struct Trajectory {
    config: TrajectoryConfig,
    map: MapArea,
    rng: Rng,
    waypoints: Vec<Waypoint>,
    /// Cells not yet visited in the current pass.
    unvisited: Vec<(u32, u32)>,
    current_cell: Option<(u32, u32)>,
}

impl Trajectory {
    /// The trajectory of the scene seeded `seed` over `map`.
    pub fn new(seed: u64, map: MapArea, config: TrajectoryConfig) -> Trajectory {
        Trajectory {
            config,
            map,
            rng: Rng::derived(seed, "trajectory", 0),
            waypoints: Vec::new(),
            unvisited: Vec::new(),
            current_cell: None,
        }
    }

    /// The trajectory of a scene (its seed, map and trajectory settings).
    pub fn of_scene(scene: &Scene) -> Trajectory {
        Trajectory::new(scene.seed, scene.map, scene.trajectory.clone())
    }

    fn next_cell(&mut self) -> (u32, u32) {
        let n = self.config.cells;
        if self.unvisited.is_empty() {
            self.unvisited = (0..n).flat_map(|r| (0..n).map(move |c| (r, c))).collect();
        }
        let chosen = match self.current_cell {
            None => self.rng.below(self.unvisited.len() as u64) as usize,
            Some((r0, c0)) => {
                let dist = |&(r, c): &(u32, u32)| r.abs_diff(r0).max(c.abs_diff(c0));
                let best = self.unvisited.iter().map(dist).min().expect("non-empty");
                let near: Vec<usize> = (0..self.unvisited.len())
                    .filter(|&i| dist(&self.unvisited[i]) == best)
                    .collect();
                *self.rng.pick(&near)
            }
        };
        let cell = self.unvisited.swap_remove(chosen);
        self.current_cell = Some(cell);
        cell
    }

    fn extend_to(&mut self, count: usize) {
        while self.waypoints.len() < count {
            let (r, c) = self.next_cell();
            let m = self.config.margin_m;
            let size = (self.map.size + 2.0 * m) / f64::from(self.config.cells);
            let target = dvec2(
                self.map.x_min - m + (f64::from(c) + self.rng.unit()) * size,
                self.map.y_min - m + (f64::from(r) + self.rng.unit()) * size,
            );
            let [h0, h1] = self.config.height_m;
            let [t0, t1] = self.config.tilt_deg;
            let height = self.rng.uniform(h0, h1);
            let tilt = self.rng.uniform(t0, t1).to_radians();
            let step = self.config.yaw_step_deg.to_radians();
            let yaw = match self.waypoints.last() {
                Some(w) => w.yaw + self.rng.uniform(-step, step),
                None => self.rng.uniform(0.0, std::f64::consts::TAU),
            };
            self.waypoints.push(Waypoint {
                target,
                height,
                tilt,
                yaw,
            });
        }
    }

    /// The pose of frame `index`.
    pub fn pose(&mut self, index: u32) -> Pose {
        let fpw = self.config.frames_per_waypoint.max(1);
        let k = (index / fpw) as usize;
        let u = f64::from(index % fpw) / f64::from(fpw);
        self.extend_to(k + 3);
        let w = |i: isize| self.waypoints[i.max(0) as usize];
        let (p0, p1, p2, p3) = (w(k as isize - 1), w(k as isize), w(k as isize + 1), w(k as isize + 2));
        let cr = |a: f64, b: f64, c: f64, d: f64| catmull_rom(a, b, c, d, u);
        let target = dvec2(
            cr(p0.target.x, p1.target.x, p2.target.x, p3.target.x),
            cr(p0.target.y, p1.target.y, p2.target.y, p3.target.y),
        );
        let [h0, h1] = self.config.height_m;
        let [t0, t1] = self.config.tilt_deg;
        let height = cr(p0.height, p1.height, p2.height, p3.height).clamp(h0, h1);
        let tilt = cr(p0.tilt, p1.tilt, p2.tilt, p3.tilt).clamp(t0.to_radians(), t1.to_radians());
        let yaw = cr(p0.yaw, p1.yaw, p2.yaw, p3.yaw);
        look_at_pose(dvec3(target.x, target.y, 0.0), height, tilt, yaw)
    }

    /// Frames `0..count`.
    pub fn poses(&mut self, count: u32) -> Vec<Pose> {
        (0..count).map(|i| self.pose(i)).collect()
    }
}

/// Uniform Catmull-Rom interpolation between p1 and p2 at u in [0, 1).
fn catmull_rom(p0: f64, p1: f64, p2: f64, p3: f64, u: f64) -> f64 {
    let u2 = u * u;
    let u3 = u2 * u;
    0.5 * (2.0 * p1 + (p2 - p0) * u + (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3) * u2 + (3.0 * p1 - p0 - 3.0 * p2 + p3) * u3)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map() -> MapArea {
        MapArea {
            x_min: -0.512,
            y_min: -0.512,
            size: 1.024,
        }
    }

    #[test]
    fn prefix_stable_and_smooth() {
        let config = TrajectoryConfig::default();
        let a = Trajectory::new(9, map(), config.clone()).poses(300);
        let mut t = Trajectory::new(9, map(), config.clone());
        let b: Vec<Pose> = (0..100).map(|i| t.pose(i)).collect();
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x, y);
        }
        // Random access equals sequential access.
        assert_eq!(Trajectory::new(9, map(), config.clone()).pose(250), a[250]);
        let mut max_step: f64 = 0.0;
        let mut max_turn: f64 = 0.0;
        for w in a.windows(2) {
            max_step = max_step.max((w[1].translation - w[0].translation).length());
            max_turn = max_turn.max(w[1].forward().angle_between(w[0].forward()).to_degrees());
            assert!(w[1].translation.z >= 0.17 && w[1].translation.z <= 0.41);
        }
        // Hand-held at 30 fps: under 1.5 m/s and 150 degrees/s.
        eprintln!("max step {max_step:.4} m, max turn {max_turn:.2} deg per frame");
        assert!(max_step < 0.05, "step {max_step}");
        assert!(max_turn < 5.0, "turn {max_turn}");
    }

    #[test]
    fn every_cell_is_visited_each_pass() {
        let config = TrajectoryConfig::default();
        let n = config.cells * config.cells;
        let mut t = Trajectory::new(3, map(), config.clone());
        t.extend_to(2 * n as usize);
        let size = (1.024 + 2.0 * config.margin_m) / f64::from(config.cells);
        for pass in 0..2 {
            let mut seen = std::collections::BTreeSet::new();
            for w in &t.waypoints[(pass * n) as usize..((pass + 1) * n) as usize] {
                let c = ((w.target.x + 0.512 + config.margin_m) / size).floor() as u32;
                let r = ((w.target.y + 0.512 + config.margin_m) / size).floor() as u32;
                seen.insert((r, c));
            }
            assert_eq!(seen.len(), n as usize);
        }
    }
}
