//! Any bytes on `keyest/<run>/weights`: decoded (hash checked) or refused, never a panic.
#![no_main]
use keyest_proto::wire::WeightsMessage;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(m) = WeightsMessage::decode(data) {
        assert_eq!(m.encode(), data);
    }
});
