//! The wall master's own windows as its controls (`voltile wall --scene-file` with window
//! tiles on rank 0): the mouse and the keys of the browser viewer, turned into scene events
//! ([`events_of`]) that the master applies to its scene, one revision per batch of input
//! ([`Steered`]).
//!
//! | input | event |
//! |---|---|
//! | left drag | trackball rotation (`rotate`), in the whole wall's coordinates |
//! | right / middle / shift drag | `pan` |
//! | wheel | `zoom` (1.1× a line) |
//! | shift + arrows | `orbit` by 5° |
//! | arrows, Page Up / Down | move the lens a quarter of its size in x, y, z |
//! | `+` / `-` | resize the lens (1.25×, 0.8×) |
//! | `z` / `Z` | zoom in / out (1.2×) |
//! | `r` | reset the camera |
//! | Esc, `q`, the window's close button | stop the wall |

use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};
use voltile_cluster::{FeedPoll, FrameLog, SceneFeed, Tile};
use voltile_protocol::{SceneEvent, SceneState};
use voltile_window::{Button, Input, Key};

/// Whether `input` asks to stop the wall: Esc, `q`, or the window's close button.
pub fn stops(input: &Input) -> bool {
    matches!(
        input,
        Input::Close
            | Input::Key {
                key: Key::Escape | Key::Char('q'),
                ..
            }
    )
}

/// What one input asks of the scene.
#[derive(Debug, Clone, PartialEq)]
pub enum Steer {
    /// These events, in order (none: the input does nothing here).
    Events(Vec<SceneEvent>),
    /// Stop the wall.
    Quit,
}

/// The events of `input` in the window of `tile`, for a wall whose virtual frame is `frame`
/// (width, height) pixels, with the scene as it is (`state`: the lens's size sets its steps).
pub fn events_of(input: &Input, tile: &Tile, frame: (u32, u32), state: &SceneState) -> Steer {
    let (fw, fh) = (frame.0.max(1) as f64, frame.1.max(1) as f64);
    // A picture pixel in the whole wall's normalized coordinates (x right, y up, [-1, 1]).
    let ndc = |p: [f64; 2]| {
        let gx = (tile.rect.x as f64 + p[0]) / fw;
        let gy = (tile.rect.y as f64 + p[1]) / fh;
        [gx * 2.0 - 1.0, 1.0 - gy * 2.0]
    };
    let one = |e: SceneEvent| Steer::Events(vec![e]);
    if stops(input) {
        return Steer::Quit;
    }
    match *input {
        Input::Close => Steer::Quit,
        Input::Drag {
            button,
            shift,
            ctrl,
            from,
            to,
        } => match (button, shift, ctrl) {
            (_, _, true) => Steer::Events(Vec::new()),
            (Button::Left, false, false) => one(SceneEvent::Rotate {
                from: ndc(from),
                to: ndc(to),
            }),
            _ => one(SceneEvent::Pan {
                dx: (to[0] - from[0]) / fw,
                dy: -(to[1] - from[1]) / fh,
                aspect: fw / fh,
            }),
        },
        Input::Wheel { lines } => one(SceneEvent::Zoom {
            factor: 1.1f64.powf(lines.clamp(-20.0, 20.0)),
        }),
        Input::Key { key, shift } => {
            let orbit = |dx: f64, dy: f64| {
                one(SceneEvent::Orbit {
                    dx_degrees: dx,
                    dy_degrees: dy,
                })
            };
            let lens = |axis: usize, sign: i64| {
                let Some(l) = &state.lens else {
                    return Steer::Events(Vec::new());
                };
                let mut delta = [0i64; 3];
                let extent = l.max[axis].saturating_sub(l.min[axis]) as i64;
                delta[axis] = sign * (extent / 4).max(1);
                one(SceneEvent::MoveLens { delta })
            };
            match (key, shift) {
                (Key::Left, true) => orbit(-5.0, 0.0),
                (Key::Right, true) => orbit(5.0, 0.0),
                (Key::Up, true) => orbit(0.0, 5.0),
                (Key::Down, true) => orbit(0.0, -5.0),
                (Key::Left, false) => lens(0, -1),
                (Key::Right, false) => lens(0, 1),
                (Key::Up, false) => lens(1, 1),
                (Key::Down, false) => lens(1, -1),
                (Key::PageUp, _) => lens(2, 1),
                (Key::PageDown, _) => lens(2, -1),
                (Key::Char('+' | '='), _) => match state.lens {
                    Some(_) => one(SceneEvent::ResizeLens { factor: 1.25 }),
                    None => Steer::Events(Vec::new()),
                },
                (Key::Char('-' | '_'), _) => match state.lens {
                    Some(_) => one(SceneEvent::ResizeLens { factor: 0.8 }),
                    None => Steer::Events(Vec::new()),
                },
                (Key::Char('z'), _) => one(SceneEvent::Zoom { factor: 1.2 }),
                (Key::Char('Z'), _) => one(SceneEvent::Zoom { factor: 1.0 / 1.2 }),
                (Key::Char('r' | 'R'), _) => one(SceneEvent::ResetCamera {}),
                _ => Steer::Events(Vec::new()),
            }
        }
    }
}

/// The master's feed steered by its windows: the revisions of `inner` (a saved scene, a
/// turntable), then one more for each batch of window input that changes the scene (the
/// input that came while a frame was drawn is applied at once, as one revision). It ends when
/// the input asks to stop (or the windows are gone), not when `inner` ends.
///
/// A feed that is not the master's to steer (`steers` false: a scene followed on a server,
/// whose viewers edit it) passes `inner` on unchanged; of the windows' input only a stop
/// counts.
pub struct Steered {
    pub inner: Box<dyn SceneFeed>,
    pub input: Receiver<(usize, Input)>,
    /// The tile of each window, by the window's index.
    pub tiles: Vec<Tile>,
    /// The wall's virtual frame.
    pub frame: (u32, u32),
    pub last: Option<(u64, SceneState)>,
    pub inner_ended: bool,
    pub steers: bool,
}

impl SceneFeed for Steered {
    fn report(&mut self, frame: &FrameLog) {
        self.inner.report(frame);
    }

    fn poll(&mut self, wait: Duration) -> Result<FeedPoll, String> {
        if !self.steers {
            if self.input.try_iter().any(|(_, i)| stops(&i)) {
                voltile_cluster::log_line("wall: stopped from the master's window");
                return Ok(FeedPoll::End);
            }
            return self.inner.poll(wait);
        }
        if !self.inner_ended {
            match self.inner.poll(wait)? {
                FeedPoll::Revision { rev, state, at } => {
                    self.last = Some((rev, (*state).clone()));
                    return Ok(FeedPoll::Revision { rev, state, at });
                }
                FeedPoll::Nothing => return Ok(FeedPoll::Nothing),
                FeedPoll::End => self.inner_ended = true,
            }
        }
        let first = match self.input.recv_timeout(wait) {
            Ok(i) => i,
            Err(RecvTimeoutError::Timeout) => return Ok(FeedPoll::Nothing),
            Err(RecvTimeoutError::Disconnected) => return Ok(FeedPoll::End),
        };
        let Some((rev, state)) = self.last.as_mut() else {
            // The scene never came (its error stopped the wall first).
            return Ok(FeedPoll::End);
        };
        let at = Instant::now();
        let mut changed = false;
        let queued: Vec<(usize, Input)> = std::iter::once(first)
            .chain(self.input.try_iter())
            .collect();
        for (window, input) in queued {
            let Some(tile) = self.tiles.get(window) else {
                continue;
            };
            match events_of(&input, tile, self.frame, state) {
                Steer::Quit => {
                    voltile_cluster::log_line("wall: stopped from the master's window");
                    return Ok(FeedPoll::End);
                }
                Steer::Events(events) => {
                    for e in events {
                        // An event the scene refuses (a lens move past the edge) changes
                        // nothing; the wall goes on.
                        if state.apply(&e).is_ok() {
                            changed = true;
                        }
                    }
                }
            }
        }
        if !changed {
            return Ok(FeedPoll::Nothing);
        }
        *rev += 1;
        Ok(FeedPoll::Revision {
            rev: *rev,
            state: Box::new(state.clone()),
            at,
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use voltile_cluster::{Output, Screen, StereoMode};
    use voltile_core::camera::PixelRect;
    use voltile_core::{Dims, Region, Spacing};

    fn tile() -> Tile {
        Tile {
            id: "r0c1".into(),
            rect: PixelRect::new(100, 50, 100, 50),
            mode: StereoMode::Mono,
            ranks: vec![0],
            output: Output::Window { fullscreen: true },
            screen: Screen::Auto(0, 0),
        }
    }

    fn state() -> SceneState {
        let mut st = SceneState::for_dataset(
            "b",
            Dims::from_array([64, 64, 64]),
            Spacing::from_array([1.0; 3]),
            1,
            (0.0, 255.0),
        );
        st.lens = None;
        st
    }

    #[test]
    fn a_left_drag_rotates_in_the_whole_walls_coordinates() {
        // The tile's top-left pixel is (100, 50) of a 200×100 wall: its centre.
        let drag = Input::Drag {
            button: Button::Left,
            shift: false,
            ctrl: false,
            from: [0.0, 0.0],
            to: [50.0, 25.0],
        };
        assert_eq!(
            events_of(&drag, &tile(), (200, 100), &state()),
            Steer::Events(vec![SceneEvent::Rotate {
                from: [0.0, 0.0],
                to: [0.5, -0.5]
            }])
        );
    }

    #[test]
    fn right_and_shift_drags_pan_by_fractions_of_the_wall_y_up() {
        for (button, shift) in [(Button::Right, false), (Button::Left, true)] {
            let drag = Input::Drag {
                button,
                shift,
                ctrl: false,
                from: [10.0, 10.0],
                to: [30.0, 0.0],
            };
            assert_eq!(
                events_of(&drag, &tile(), (200, 100), &state()),
                Steer::Events(vec![SceneEvent::Pan {
                    dx: 0.1,
                    dy: 0.1,
                    aspect: 2.0
                }])
            );
        }
    }

    #[test]
    fn keys_are_the_viewers() {
        let mut st = state();
        let key = |key, shift| Input::Key { key, shift };
        let t = tile();
        let ev = |i: Input, st: &SceneState| events_of(&i, &t, (200, 100), st);
        assert_eq!(ev(key(Key::Escape, false), &st), Steer::Quit);
        assert_eq!(ev(key(Key::Char('q'), false), &st), Steer::Quit);
        assert_eq!(ev(Input::Close, &st), Steer::Quit);
        assert_eq!(
            ev(key(Key::Left, true), &st),
            Steer::Events(vec![SceneEvent::Orbit {
                dx_degrees: -5.0,
                dy_degrees: 0.0
            }])
        );
        // Without a lens the lens keys do nothing; with one they move it by a quarter.
        assert_eq!(ev(key(Key::Up, false), &st), Steer::Events(Vec::new()));
        st.apply(&SceneEvent::SetLens {
            region: Some(Region::new([0, 0, 0], [16, 8, 40])),
        })
        .unwrap();
        assert_eq!(
            ev(key(Key::Up, false), &st),
            Steer::Events(vec![SceneEvent::MoveLens { delta: [0, 2, 0] }])
        );
        assert_eq!(
            ev(key(Key::PageDown, false), &st),
            Steer::Events(vec![SceneEvent::MoveLens { delta: [0, 0, -10] }])
        );
        assert_eq!(
            ev(key(Key::Char('Z'), true), &st),
            Steer::Events(vec![SceneEvent::Zoom { factor: 1.0 / 1.2 }])
        );
        assert_eq!(
            ev(Input::Wheel { lines: 2.0 }, &st),
            Steer::Events(vec![SceneEvent::Zoom {
                factor: 1.1f64.powf(2.0)
            }])
        );
    }
}
