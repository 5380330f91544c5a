//! The arm in 3D for Foxglove: one frame per link and per motor from the measured angles
//! (planar arm, joints about z), and the static geometry that rides on them.
//!
//! Frames: `world` → `link1` → … → `link<n>` → `tip`. Link i's frame turns by q_L,i about z at
//! its joint, which sits at the end of link i-1 (its length along x). Motor i's frame
//! `motor<i>` sits on the same joint and turns by q_a,i (the motor angle on the joint side),
//! so the spring twist q_a - q_L shows as the marker of the motor against its link.

use foxglove::messages::{
    Color, CubePrimitive, CylinderPrimitive, FrameTransform, FrameTransforms, Pose, Quaternion,
    SceneEntity, SceneUpdate, Timestamp, Vector3,
};

/// The world frame's name.
pub const WORLD: &str = "world";

/// Name of link `i`'s frame (0-based `i`).
pub fn link_frame(i: usize) -> String {
    format!("link{}", i + 1)
}

/// Name of motor `i`'s frame.
pub fn motor_frame(i: usize) -> String {
    format!("motor{}", i + 1)
}

/// A rotation by `angle` about z.
pub fn about_z(angle: f64) -> Quaternion {
    let h = 0.5 * angle;
    Quaternion {
        x: 0.0,
        y: 0.0,
        z: h.sin(),
        w: h.cos(),
    }
}

fn v(x: f64, y: f64, z: f64) -> Vector3 {
    Vector3 { x, y, z }
}

fn stamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

/// The arm's geometry: link lengths [m].
#[derive(Debug, Clone, PartialEq)]
pub struct Arm {
    /// L_i per link.
    pub link_length_m: Vec<f64>,
}

impl Arm {
    /// Every frame at link angles `q_l` and motor angles `q_a` (the first n entries used),
    /// stamped `t_ns`.
    pub fn transforms(&self, q_l: &[f64], q_a: &[f64], t_ns: u64) -> FrameTransforms {
        let n = self.link_length_m.len().min(q_l.len()).min(q_a.len());
        let mut transforms = Vec::with_capacity(2 * n + 1);
        let tf = |parent: &str, child: String, along: f64, angle: f64| FrameTransform {
            timestamp: Some(stamp(t_ns)),
            parent_frame_id: parent.to_owned(),
            child_frame_id: child,
            translation: Some(v(along, 0.0, 0.0)),
            rotation: Some(about_z(angle)),
        };
        for i in 0..n {
            let (parent, along) = if i == 0 {
                (WORLD.to_owned(), 0.0)
            } else {
                (link_frame(i - 1), self.link_length_m[i - 1])
            };
            transforms.push(tf(&parent, link_frame(i), along, q_l[i]));
            transforms.push(tf(&parent, motor_frame(i), along, q_a[i]));
        }
        if n > 0 {
            transforms.push(tf(
                &link_frame(n - 1),
                "tip".to_owned(),
                self.link_length_m[n - 1],
                0.0,
            ));
        }
        FrameTransforms { transforms }
    }

    /// The links (bars along x of their frames) and the motors (discs at the joints, with a
    /// marker along the motor frame's x), frame-locked, so only the transforms move them.
    pub fn scene(&self, t_ns: u64) -> SceneUpdate {
        let link_color = Color {
            r: 0.2,
            g: 0.45,
            b: 0.85,
            a: 1.0,
        };
        let motor_color = Color {
            r: 0.85,
            g: 0.35,
            b: 0.2,
            a: 1.0,
        };
        let pose = |x: f64| Pose {
            position: Some(v(x, 0.0, 0.0)),
            orientation: Some(about_z(0.0)),
        };
        let mut entities = Vec::new();
        for (i, &l) in self.link_length_m.iter().enumerate() {
            let w = 0.06 * l.max(0.1);
            entities.push(SceneEntity {
                timestamp: Some(stamp(t_ns)),
                frame_id: link_frame(i),
                id: link_frame(i),
                frame_locked: true,
                cubes: vec![CubePrimitive {
                    pose: Some(pose(0.5 * l)),
                    size: Some(v(l, w, w)),
                    color: Some(link_color),
                }],
                ..Default::default()
            });
            entities.push(SceneEntity {
                timestamp: Some(stamp(t_ns)),
                frame_id: motor_frame(i),
                id: motor_frame(i),
                frame_locked: true,
                cylinders: vec![CylinderPrimitive {
                    pose: Some(Pose {
                        position: Some(v(0.0, 0.0, -1.5 * w)),
                        orientation: Some(about_z(0.0)),
                    }),
                    size: Some(v(3.0 * w, 3.0 * w, w)),
                    bottom_scale: 1.0,
                    top_scale: 1.0,
                    color: Some(motor_color),
                }],
                cubes: vec![CubePrimitive {
                    pose: Some(Pose {
                        position: Some(v(1.5 * w, 0.0, -1.5 * w)),
                        orientation: Some(about_z(0.0)),
                    }),
                    size: Some(v(1.5 * w, 0.3 * w, 1.1 * w)),
                    color: Some(Color {
                        r: 1.0,
                        g: 1.0,
                        b: 1.0,
                        a: 1.0,
                    }),
                }],
                ..Default::default()
            });
        }
        SceneUpdate {
            deletions: Vec::new(),
            entities,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Composes the planar transforms from `world` to `frame` and returns (x, y, angle).
    fn pose_of(tfs: &FrameTransforms, frame: &str) -> (f64, f64, f64) {
        let mut chain = Vec::new();
        let mut f = frame.to_owned();
        while f != WORLD {
            let t = tfs
                .transforms
                .iter()
                .find(|t| t.child_frame_id == f)
                .expect("a parent");
            chain.push(t.clone());
            f = t.parent_frame_id.clone();
        }
        let (mut x, mut y, mut a) = (0.0f64, 0.0f64, 0.0f64);
        for t in chain.iter().rev() {
            let tr = t.translation.expect("translation");
            let r = t.rotation.expect("rotation");
            x += a.cos() * tr.x - a.sin() * tr.y;
            y += a.sin() * tr.x + a.cos() * tr.y;
            a += 2.0 * r.z.atan2(r.w);
        }
        (x, y, a)
    }

    #[test]
    fn the_tip_is_at_the_planar_forward_kinematics() {
        let arm = Arm {
            link_length_m: vec![2.0, 1.5, 0.5],
        };
        let (q1, q2, q3) = (0.3f64, -1.1f64, 0.7f64);
        let tfs = arm.transforms(&[q1, q2, q3], &[0.31, -1.09, 0.69], 5);
        let (x, y, a) = pose_of(&tfs, "tip");
        let want_x = 2.0 * q1.cos() + 1.5 * (q1 + q2).cos() + 0.5 * (q1 + q2 + q3).cos();
        let want_y = 2.0 * q1.sin() + 1.5 * (q1 + q2).sin() + 0.5 * (q1 + q2 + q3).sin();
        assert!(
            (x - want_x).abs() < 1e-12 && (y - want_y).abs() < 1e-12,
            "{x} {y}"
        );
        assert!((a - (q1 + q2 + q3)).abs() < 1e-12);
        // Motor 2 sits on joint 2 and turns by its own angle relative to link 1.
        let (mx, _, ma) = pose_of(&tfs, "motor2");
        assert!((mx - 2.0 * q1.cos()).abs() < 1e-12 && (ma - (q1 - 1.09)).abs() < 1e-12);
        assert_eq!(tfs.transforms.len(), 7);
    }

    #[test]
    fn the_scene_has_a_bar_per_link_and_a_disc_per_motor_on_their_frames() {
        let arm = Arm {
            link_length_m: vec![2.0, 2.0],
        };
        let s = arm.scene(0);
        assert_eq!(s.entities.len(), 4);
        let l2 = s.entities.iter().find(|e| e.id == "link2").expect("link2");
        assert_eq!(l2.frame_id, "link2");
        assert!(l2.frame_locked);
        assert_eq!(l2.cubes[0].size.map(|s| s.x), Some(2.0));
    }
}
