//! `docs/protocol.md`'s ROS 2 golden vector decodes to what the document
//! says, and the encoder writes exactly it.

use teleop_protocol::ros2::{self, Header, Point, Pose, PoseStamped, Quaternion, RosTime};

#[test]
fn the_documents_ros2_golden_vector_is_the_codecs() {
    let doc = include_str!("../../docs/protocol.md");
    let block = doc
        .split("```ros2-golden\n")
        .nth(1)
        .and_then(|rest| rest.split("```").next())
        .expect("docs/protocol.md has a ros2-golden block");
    let hex: String = block.split_whitespace().collect();
    let bytes: Vec<u8> = (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).expect("hex digits"))
        .collect();
    let expected = PoseStamped {
        header: Header { stamp: RosTime { sec: 7, nanosec: 500 }, frame_id: "map".into() },
        pose: Pose { position: Point { x: 1.0, y: -2.0, z: 0.5 }, orientation: Quaternion::default() },
    };
    assert_eq!(ros2::decode::<PoseStamped>(&bytes), Ok(expected.clone()));
    assert_eq!(ros2::encode(&expected).unwrap(), bytes);
}
