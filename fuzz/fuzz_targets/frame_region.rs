//! Fuzzes the binary frame and region decoders (`decode_frame`, `decode_region`): no panic,
//! and a decoded region re-encodes to a message that decodes to the same header and payload.
#![no_main]
use libfuzzer_sys::fuzz_target;
use voltile_fuzz::LimitAlloc;
use voltile_protocol::{decode_frame, decode_region, encode_region};

#[global_allocator]
static ALLOC: LimitAlloc = LimitAlloc;

fuzz_target!(|data: &[u8]| {
    let _ = decode_frame(data);
    if let Ok((h, payload)) = decode_region(data) {
        let again = encode_region(&h, payload);
        match decode_region(&again) {
            Ok((h2, p2)) => {
                assert_eq!(h2, h);
                assert_eq!(p2, payload);
            }
            Err(e) => panic!("a decoded region does not decode again: {e}"),
        }
    }
});
