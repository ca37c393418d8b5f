//! Any bytes on `keyest/<run>/traj/*`: the decoder returns a chunk or an error, never panics,
//! and a chunk it accepts re-encodes to the same bytes.
#![no_main]
use keyest_proto::wire::TrajectoryChunk;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(c) = TrajectoryChunk::decode(data) {
        assert_eq!(c.encode(), data);
    }
});
