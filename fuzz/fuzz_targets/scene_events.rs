//! Fuzzes scene messages: each line of the input is parsed with `ClientMessage::from_json`, and
//! every event is applied to a valid `SceneState`. A refused event must leave the state as it
//! was; an applied one must leave a state that serialises and parses back.
#![no_main]
use libfuzzer_sys::fuzz_target;
use voltile_core::{Dims, Spacing};
use voltile_fuzz::LimitAlloc;
use voltile_protocol::{ClientMessage, SceneState};

#[global_allocator]
static ALLOC: LimitAlloc = LimitAlloc;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let mut state = SceneState::for_dataset(
        "fuzz",
        Dims::new(64, 48, 32),
        Spacing {
            x: 1.0,
            y: 1.0,
            z: 2.0,
        },
        3,
        (0.0, 255.0),
    );
    for line in text.lines().take(64) {
        let Ok(ClientMessage::Event(ev)) = ClientMessage::from_json(line) else {
            continue;
        };
        let before = state.clone();
        if state.apply(&ev).is_err() {
            assert_eq!(state, before, "a refused event changed the state");
        }
    }
    let json = serde_json::to_string(&state).unwrap_or_default();
    let back: Result<SceneState, _> = serde_json::from_str(&json);
    assert!(back.is_ok(), "state does not parse back: {json}");
});
