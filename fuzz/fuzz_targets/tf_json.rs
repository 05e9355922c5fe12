//! Fuzzes transfer-function JSON (`TransferFunction::from_json`): whatever parses must
//! rasterise (1D and 2D) and survive a round trip through `to_json`.
#![no_main]
use libfuzzer_sys::fuzz_target;
use voltile_core::tf::TransferFunction;
use voltile_fuzz::LimitAlloc;

#[global_allocator]
static ALLOC: LimitAlloc = LimitAlloc;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(tf) = TransferFunction::from_json(text) else {
        return;
    };
    let lut = tf.rasterize_1d(64);
    assert_eq!(lut.rgba.len(), 64);
    let lut2 = tf.rasterize_2d(32, 16);
    assert_eq!(lut2.rgba.len(), 32 * 16);
    let _ = tf.rasterize_1d_max(32, 8);
    let again = TransferFunction::from_json(&tf.to_json());
    assert!(
        again.is_ok(),
        "a valid transfer function does not reload: {again:?}"
    );
});
