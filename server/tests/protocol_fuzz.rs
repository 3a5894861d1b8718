//! Property tests of the message decoders: arbitrary bytes and arbitrary JSON never panic, and
//! whatever decodes maps to a valid action.

use std::time::Instant;

use momart_server::protocol::{ClientEvent, ControlMessage};
use momart_server::teleop::{InputMapper, MapperConfig};
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(4000))]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        let _ = ControlMessage::decode(&bytes);
        let _ = ClientEvent::decode(&bytes);
    }

    #[test]
    fn decoded_control_messages_always_give_a_finite_action(
        seq in any::<u64>(),
        position in proptest::option::of(proptest::array::uniform3(-200.0f64..200.0)),
        quaternion in proptest::array::uniform4(-1.5f64..1.5),
        joystick in proptest::option::of(proptest::array::uniform2(-2.0f64..2.0)),
        clutch in any::<bool>(),
    ) {
        let message = serde_json::json!({
            "v": 1, "seq": seq, "clutch": clutch, "joystick": joystick,
            "phone": { "position": position, "orientation": quaternion },
        });
        let bytes = serde_json::to_vec(&message).expect("json");
        if let Ok(m) = ControlMessage::decode(&bytes) {
            let now = Instant::now();
            let mut mapper = InputMapper::new(MapperConfig::default());
            mapper.on_control(m, now);
            for raw in [mapper.action(now), mapper.action(now)].map(|a| *a.as_array()) {
                prop_assert!(raw.iter().all(|v| v.is_finite() && v.abs() <= 1.0));
            }
        }
    }
}
