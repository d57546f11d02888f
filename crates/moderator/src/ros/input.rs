//! The robot's ROS inputs: rosbridge `publish` operations on the pose and merge topics,
//! decoded and checked field by field (an error names the field).

use serde_json::Value;
use v2x::geo::LocalFrame;
use v2x::merge::MergeSignal;

use super::{MergeType, PoseType};
use crate::pose::PoseSignal;

/// One input from ROS for the decision loop.
#[derive(Debug, Clone, PartialEq)]
pub enum RosInput {
    Pose(PoseSignal),
    Merge(MergeSignal),
}

/// Turns rosbridge `publish` operations on the subscribed topics into inputs.
#[derive(Debug, Clone)]
pub struct InputDecoder {
    pub pose: Option<(String, PoseType)>,
    pub pose_frame: String,
    pub anchor: LocalFrame,
    pub x_heading_deg: f64,
    pub merge: Option<(String, MergeType)>,
}

fn num(v: &Value, path: &str) -> Result<f64, String> {
    let mut cur = v;
    for k in path.split('.') {
        cur = cur.get(k).ok_or_else(|| format!("field `{path}` missing"))?;
    }
    let x = cur.as_f64().ok_or_else(|| format!("field `{path}` is not a number"))?;
    if x.is_finite() {
        Ok(x)
    } else {
        Err(format!("field `{path}` is not finite"))
    }
}

impl InputDecoder {
    /// The subscriptions to send on (re)connection: (topic, type).
    pub fn subscriptions(&self) -> Vec<(String, &'static str)> {
        let mut s = Vec::new();
        if let Some((t, ty)) = &self.pose {
            s.push((t.clone(), ty.ros_name()));
        }
        if let Some((t, ty)) = &self.merge {
            s.push((t.clone(), ty.ros_name()));
        }
        s
    }

    /// A text frame from rosbridge: `None` if it is not a message on one of our topics (status
    /// and other operations), else the input or why it is refused (naming topic and field).
    pub fn decode(&self, text: &str) -> Option<Result<RosInput, String>> {
        let v: Value = serde_json::from_str(text).ok()?;
        if v.get("op")?.as_str()? != "publish" {
            return None;
        }
        let topic = v.get("topic")?.as_str()?;
        let msg = v.get("msg")?;
        if let Some((t, ty)) = &self.pose {
            if t == topic {
                return Some(
                    self.pose_from(*ty, msg)
                        .map(RosInput::Pose)
                        .map_err(|e| format!("{topic} ({}): {e}", ty.ros_name())),
                );
            }
        }
        if let Some((t, ty)) = &self.merge {
            if t == topic {
                return Some(
                    merge_from(*ty, msg).map(RosInput::Merge).map_err(|e| format!("{topic} ({}): {e}", ty.ros_name())),
                );
            }
        }
        None
    }

    fn pose_from(&self, ty: PoseType, msg: &Value) -> Result<PoseSignal, String> {
        let signal = match ty {
            PoseType::NavSatFix => {
                // sensor_msgs/NavSatStatus: STATUS_NO_FIX = -1.
                if num(msg, "status.status")? < 0.0 {
                    return Err("status.status = -1 (no fix)".into());
                }
                PoseSignal {
                    lat: Some(num(msg, "latitude")?),
                    lon: Some(num(msg, "longitude")?),
                    east_m: None,
                    north_m: None,
                    heading_deg: None,
                    speed_mps: None,
                    heading_confidence_deg: None,
                    speed_confidence_mps: None,
                }
            }
            PoseType::PoseStamped | PoseType::Odometry => {
                let frame = msg.get("header").and_then(|h| h.get("frame_id")).and_then(Value::as_str).unwrap_or("");
                if frame.trim_start_matches('/') != self.pose_frame.trim_start_matches('/') {
                    return Err(format!(
                        "header.frame_id = \"{frame}\", expected \"{}\" (ros.pose_frame)",
                        self.pose_frame
                    ));
                }
                let pose = if ty == PoseType::Odometry { "pose.pose" } else { "pose" };
                let (x, y) = (num(msg, &format!("{pose}.position.x"))?, num(msg, &format!("{pose}.position.y"))?);
                let q = ["x", "y", "z", "w"].map(|k| num(msg, &format!("{pose}.orientation.{k}")));
                let heading_deg = match q {
                    [Ok(qx), Ok(qy), Ok(qz), Ok(qw)] if (qx * qx + qy * qy + qz * qz + qw * qw) > 1e-6 => {
                        // Yaw about z (counter-clockwise from the frame's x axis).
                        let yaw = (2.0 * (qw * qz + qx * qy)).atan2(1.0 - 2.0 * (qy * qy + qz * qz));
                        Some((self.x_heading_deg - yaw.to_degrees()).rem_euclid(360.0))
                    }
                    _ => None,
                };
                let speed_mps = if ty == PoseType::Odometry {
                    Some(num(msg, "twist.twist.linear.x")?.hypot(num(msg, "twist.twist.linear.y")?))
                } else {
                    None
                };
                let (e, n) = self.frame_to_enu(x, y);
                let (lat, lon) = self.anchor.to_wgs84(e, n);
                PoseSignal {
                    lat: Some(lat),
                    lon: Some(lon),
                    east_m: None,
                    north_m: None,
                    heading_deg,
                    speed_mps,
                    heading_confidence_deg: None,
                    speed_confidence_mps: None,
                }
            }
        };
        signal.validate()
    }

    /// (east, north) metres of a point in the pose frame: its x axis points to compass heading h,
    /// its y axis 90° counter-clockwise of it.
    pub fn frame_to_enu(&self, x: f64, y: f64) -> (f64, f64) {
        let h = self.x_heading_deg.to_radians();
        (x * h.sin() - y * h.cos(), x * h.cos() + y * h.sin())
    }
}

fn merge_from(ty: MergeType, msg: &Value) -> Result<MergeSignal, String> {
    match ty {
        MergeType::Bool => msg
            .get("data")
            .and_then(Value::as_bool)
            .map(MergeSignal::bare)
            .ok_or_else(|| "field `data` is not a bool".to_string()),
        MergeType::JsonString => {
            let s =
                msg.get("data").and_then(Value::as_str).ok_or_else(|| "field `data` is not a string".to_string())?;
            MergeSignal::parse(s.as_bytes()).map_err(|e| e.to_string())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decoder() -> InputDecoder {
        InputDecoder {
            pose: Some(("/robot/pose".into(), PoseType::PoseStamped)),
            pose_frame: "map".into(),
            anchor: LocalFrame::new(52.267, 10.521),
            x_heading_deg: 90.0,
            merge: Some(("/robot/merge".into(), MergeType::Bool)),
        }
    }

    #[test]
    fn pose_stamped_in_enu_map_frame() {
        let d = decoder();
        // 90° yaw (x → north): quaternion (0, 0, sin 45°, cos 45°) → compass heading 0 (North).
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let text = format!(
            r#"{{"op":"publish","topic":"/robot/pose","msg":{{"header":{{"frame_id":"map"}},"pose":{{"position":{{"x":30.0,"y":-5.0,"z":0}},"orientation":{{"x":0,"y":0,"z":{s},"w":{s}}}}}}}}}"#
        );
        let Some(Ok(RosInput::Pose(p))) = d.decode(&text) else { panic!("{:?}", d.decode(&text)) };
        let (e, n) = d.anchor.to_local(p.lat.unwrap(), p.lon.unwrap());
        assert!((e - 30.0).abs() < 1e-6 && (n + 5.0).abs() < 1e-6, "{e} {n}");
        assert!(p.heading_deg.unwrap().abs() < 1e-9 || (p.heading_deg.unwrap() - 360.0).abs() < 1e-9);
        // A frame whose x axis points North (heading 0): x = 10 is 10 m north, y = 10 m west.
        let d2 = InputDecoder { x_heading_deg: 0.0, ..decoder() };
        let (e, n) = d2.frame_to_enu(10.0, 10.0);
        assert!((e + 10.0).abs() < 1e-9 && (n - 10.0).abs() < 1e-9);
    }

    #[test]
    fn refusals_name_the_field() {
        let d = decoder();
        let wrong_frame = r#"{"op":"publish","topic":"/robot/pose","msg":{"header":{"frame_id":"odom"},"pose":{"position":{"x":1,"y":2},"orientation":{"x":0,"y":0,"z":0,"w":1}}}}"#;
        assert!(d.decode(wrong_frame).unwrap().unwrap_err().contains("frame_id"));
        let missing =
            r#"{"op":"publish","topic":"/robot/pose","msg":{"header":{"frame_id":"map"},"pose":{"position":{"x":1}}}}"#;
        assert!(d.decode(missing).unwrap().unwrap_err().contains("pose.position.y"));
        let fix = InputDecoder { pose: Some(("/fix".into(), PoseType::NavSatFix)), ..decoder() };
        let no_fix =
            r#"{"op":"publish","topic":"/fix","msg":{"status":{"status":-1},"latitude":52.0,"longitude":10.0}}"#;
        assert!(fix.decode(no_fix).unwrap().unwrap_err().contains("no fix"));
        let far = r#"{"op":"publish","topic":"/fix","msg":{"status":{"status":0},"latitude":95.0,"longitude":10.0}}"#;
        assert!(fix.decode(far).unwrap().is_err());
        assert!(d
            .decode(r#"{"op":"publish","topic":"/robot/merge","msg":{"data":"yes"}}"#)
            .unwrap()
            .unwrap_err()
            .contains("bool"));
        assert_eq!(
            d.decode(r#"{"op":"publish","topic":"/robot/merge","msg":{"data":true}}"#).unwrap().unwrap(),
            RosInput::Merge(MergeSignal::bare(true))
        );
        // Not ours: other topics, other operations, not JSON.
        assert!(d.decode(r#"{"op":"publish","topic":"/other","msg":{}}"#).is_none());
        assert!(d.decode(r#"{"op":"status","level":"error","msg":"x"}"#).is_none());
        assert!(d.decode("nonsense").is_none());
    }

    #[test]
    fn odometry_gives_speed_and_json_merge_parses() {
        let d = InputDecoder {
            pose: Some(("/odom".into(), PoseType::Odometry)),
            merge: Some(("/m".into(), MergeType::JsonString)),
            ..decoder()
        };
        let odom = r#"{"op":"publish","topic":"/odom","msg":{"header":{"frame_id":"/map"},"pose":{"pose":{"position":{"x":0,"y":0},"orientation":{"x":0,"y":0,"z":0,"w":1}}},"twist":{"twist":{"linear":{"x":1.2,"y":0.5}}}}}"#;
        let Some(Ok(RosInput::Pose(p))) = d.decode(odom) else { panic!() };
        assert!((p.speed_mps.unwrap() - 1.3).abs() < 1e-9 && (p.heading_deg.unwrap() - 90.0).abs() < 1e-9);
        let m = r#"{"op":"publish","topic":"/m","msg":{"data":"{\"merge\": true, \"camera\": \"gate\"}"}}"#;
        let Some(Ok(RosInput::Merge(s))) = d.decode(m) else { panic!() };
        assert!(s.merge && s.camera.as_deref() == Some("gate"));
    }
}
