//! `voltile-window` puts pictures on screens: one window per wall tile, each a CPU framebuffer
//! (winit + softbuffer, X11), fullscreen on its monitor or placed at a position of its X
//! screen, and the keyboard and mouse input of those windows for the wall's master.
//!
//! [`Windows::open`] starts one thread that owns the event loop and every window of the
//! process (winit allows one event loop per process; X11 lets it run on any thread), so that
//! the caller's own loop — the wall's frame loop, which waits in MPI — never has to pump
//! window events. The caller hands pictures over with [`Windows::show`], which returns once the
//! picture is on screen (or with an error, within a bound); the window thread redraws the last
//! picture whenever the X server asks (an expose). Input arrives on the caller's channel as
//! [`Input`]: drags in the picture's pixels, wheel lines, keys,
//! and a window's close button.
//!
//! A picture smaller than its window (a fullscreen window on a larger monitor) is shown
//! centred on black, pixel for pixel: never scaled, so a tile's pixels are the renderer's.
//! Alpha is composited over black.
//!
//! Errors name the display and what failed; with no X display at all
//! ([`WindowError::NoDisplay`]) nothing is loaded or opened.

use std::num::NonZeroU32;
use std::sync::Arc;
use std::sync::mpsc::{Sender, SyncSender, sync_channel};
use std::thread::JoinHandle;
use std::time::Duration;
use winit::application::ApplicationHandler;
use winit::dpi::{PhysicalPosition, PhysicalSize};
use winit::event::{ElementState, MouseButton, MouseScrollDelta, WindowEvent};
use winit::event_loop::{ActiveEventLoop, EventLoop, EventLoopProxy};
use winit::keyboard::{Key as WinitKey, ModifiersState, NamedKey};
use winit::platform::x11::EventLoopBuilderExtX11;
use winit::window::{Fullscreen, Window, WindowId};

/// Errors of the windows.
#[derive(Debug, thiserror::Error)]
pub enum WindowError {
    /// No X display to open windows on.
    #[error(
        "no X display to open the tiles' windows on: DISPLAY is not set (run under an X server or Xvfb, or give the tiles output \"png\")"
    )]
    NoDisplay,
    /// The display could not be opened, or a window on it.
    #[error("display {display}: {why}")]
    Open { display: String, why: String },
    /// Showing a picture failed, or took longer than allowed.
    #[error("display {display}, window {window:?}: {why}")]
    Show {
        display: String,
        window: String,
        why: String,
    },
    /// The window thread is gone (its event loop ended or failed).
    #[error("display {display}: the windows' event loop has ended")]
    Gone { display: String },
}

/// One window to open.
#[derive(Debug, Clone, PartialEq)]
pub struct WindowSpec {
    /// Its name in errors and its title bar.
    pub title: String,
    /// The size of its pictures (the window's inner size when not fullscreen).
    pub width: u32,
    pub height: u32,
    /// Its top-left corner on the X screen (with fullscreen: which monitor it fills).
    pub x: i32,
    pub y: i32,
    /// Cover the monitor that holds (`x`, `y`) (else the primary one), borderless, the
    /// picture centred on black.
    pub fullscreen: bool,
}

/// A mouse button.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Button {
    Left,
    Middle,
    Right,
}

/// A key the wall's master knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    Left,
    Right,
    Up,
    Down,
    PageUp,
    PageDown,
    Escape,
    /// A key that types this character (with the modifiers applied: `Z` with shift).
    Char(char),
}

/// Input from one window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Input {
    /// The pointer moved with `button` held, from → to, in pixels of the window's picture
    /// (x right, y down; outside the picture when the pointer is).
    Drag {
        button: Button,
        shift: bool,
        ctrl: bool,
        from: [f64; 2],
        to: [f64; 2],
    },
    /// The wheel turned by `lines` (positive: away from the user).
    Wheel { lines: f64 },
    /// A key was pressed.
    Key { key: Key, shift: bool },
    /// The window's close button, or the window destroyed by someone else (a close button
    /// leaves the window: the owner decides).
    Close,
}

/// What the caller asks of the window thread.
enum Command {
    Show {
        window: usize,
        picture: Picture,
        done: SyncSender<Result<(), String>>,
    },
    Exit,
}

/// A picture as the framebuffer takes it: 0RGB words, rows top first ([`Picture::from_rgba`];
/// made before a wall's swap barrier, so that showing it after is only the copy to the screen).
#[derive(Debug)]
pub struct Picture {
    width: u32,
    height: u32,
    words: Vec<u32>,
}

impl Picture {
    /// `rgba` (`width` × `height`, straight alpha, rows top first) composited over black as
    /// the framebuffer's words; an error names the sizes that disagree.
    pub fn from_rgba(rgba: &[u8], width: u32, height: u32) -> Result<Picture, String> {
        if rgba.len() != width as usize * height as usize * 4 {
            return Err(format!(
                "{} bytes are not a {width}×{height} RGBA picture",
                rgba.len()
            ));
        }
        Ok(Picture {
            width,
            height,
            words: to_words(rgba),
        })
    }
}

/// The windows of this process and their thread.
pub struct Windows {
    display: String,
    titles: Vec<String>,
    proxy: EventLoopProxy<Command>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for Windows {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Windows")
            .field("display", &self.display)
            .field("titles", &self.titles)
            .finish()
    }
}

/// How long opening the windows may take before it is an error.
const OPEN_TIMEOUT: Duration = Duration::from_secs(20);

/// The X display windows open on (`$DISPLAY`), or [`WindowError::NoDisplay`]: a check that
/// loads and opens nothing.
pub fn display() -> Result<String, WindowError> {
    match std::env::var("DISPLAY") {
        Ok(d) if !d.is_empty() => Ok(d),
        _ => Err(WindowError::NoDisplay),
    }
}

impl Windows {
    /// Opens `specs` (at least one) on the X display of `$DISPLAY`, and waits until every
    /// window exists (at most 20 s). Their input goes to `input` as `(window index, input)`,
    /// in the order it happened (a receiver that is gone is fine: the input is dropped).
    pub fn open(
        specs: Vec<WindowSpec>,
        input: Sender<(usize, Input)>,
    ) -> Result<Windows, WindowError> {
        let display = display()?;
        let titles: Vec<String> = specs.iter().map(|s| s.title.clone()).collect();
        let (ready_tx, ready_rx) = sync_channel(1);
        let thread = std::thread::Builder::new()
            .name("voltile-windows".into())
            .spawn(move || run_loop(specs, ready_tx, input))
            .map_err(|e| WindowError::Open {
                display: display.clone(),
                why: format!("starting the window thread: {e}"),
            })?;
        let open_failed = |why: String| WindowError::Open {
            display: display.clone(),
            why,
        };
        let proxy = match ready_rx.recv_timeout(OPEN_TIMEOUT) {
            Ok(Ok(proxy)) => proxy,
            Ok(Err(why)) => {
                let _ = thread.join();
                return Err(open_failed(why));
            }
            Err(_) => {
                return Err(open_failed(format!(
                    "the windows did not open within {} s",
                    OPEN_TIMEOUT.as_secs()
                )));
            }
        };
        Ok(Windows {
            display,
            titles,
            proxy,
            thread: Some(thread),
        })
    }

    /// The X display the windows are on.
    pub fn display(&self) -> &str {
        &self.display
    }

    /// Shows `rgba` (`width` × `height`, straight alpha, rows top first) in window `window`
    /// (the index of its spec), and returns once it is on screen; an error after `timeout`.
    pub fn show(
        &self,
        window: usize,
        rgba: &[u8],
        width: u32,
        height: u32,
        timeout: Duration,
    ) -> Result<(), WindowError> {
        match Picture::from_rgba(rgba, width, height) {
            Ok(picture) => self.show_picture(window, picture, timeout),
            Err(why) => Err(WindowError::Show {
                display: self.display.clone(),
                window: self.titles.get(window).cloned().unwrap_or_default(),
                why,
            }),
        }
    }

    /// [`Windows::show`] of a picture converted already.
    pub fn show_picture(
        &self,
        window: usize,
        picture: Picture,
        timeout: Duration,
    ) -> Result<(), WindowError> {
        let name = self.titles.get(window).cloned().unwrap_or_default();
        let failed = |why: String| WindowError::Show {
            display: self.display.clone(),
            window: name.clone(),
            why,
        };
        if window >= self.titles.len() {
            return Err(failed(format!(
                "no such window (this process has {})",
                self.titles.len()
            )));
        }
        let (done, shown) = sync_channel(1);
        self.proxy
            .send_event(Command::Show {
                window,
                picture,
                done,
            })
            .map_err(|_| WindowError::Gone {
                display: self.display.clone(),
            })?;
        match shown.recv_timeout(timeout) {
            Ok(Ok(())) => Ok(()),
            Ok(Err(why)) => Err(failed(why)),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => Err(failed(format!(
                "the picture was not on screen within {:.1} s",
                timeout.as_secs_f64()
            ))),
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => Err(WindowError::Gone {
                display: self.display.clone(),
            }),
        }
    }
}

impl Drop for Windows {
    /// Closes the windows: the event loop ends and its thread is joined (it ends at once; a
    /// thread that does not is left to the process's exit).
    fn drop(&mut self) {
        if self.proxy.send_event(Command::Exit).is_ok()
            && let Some(t) = self.thread.take()
        {
            let _ = t.join();
        }
    }
}

/// RGBA bytes (straight alpha) as 0RGB words, composited over black (rounded).
fn to_words(rgba: &[u8]) -> Vec<u32> {
    rgba.chunks_exact(4)
        .map(|p| {
            let a = p[3] as u32;
            let over = |c: u8| (c as u32 * a + 127) / 255;
            (over(p[0]) << 16) | (over(p[1]) << 8) | over(p[2])
        })
        .collect()
}

/// Where a picture sits in a window of `window` pixels: centred, whole pixels (the top-left
/// corner of the picture in the window; negative when the picture is larger, which crops it).
fn picture_offset(window: (u32, u32), picture: (u32, u32)) -> (i64, i64) {
    (
        (window.0 as i64 - picture.0 as i64) / 2,
        (window.1 as i64 - picture.1 as i64) / 2,
    )
}

/// The window thread: builds the event loop (X11, off the main thread), hands its proxy to
/// [`Windows::open`] once the windows exist (or why they could not), and runs until told to
/// exit.
fn run_loop(specs: Vec<WindowSpec>, ready: Ready, input: Sender<(usize, Input)>) {
    let event_loop = match EventLoop::<Command>::with_user_event()
        .with_x11()
        .with_any_thread(true)
        .build()
    {
        Ok(l) => l,
        Err(e) => {
            let _ = ready.send(Err(format!("opening the X display: {e}")));
            return;
        }
    };
    let proxy = event_loop.create_proxy();
    let mut app = App {
        specs,
        slots: Vec::new(),
        ready: Some((ready, proxy)),
        input,
        modifiers: ModifiersState::empty(),
    };
    if let Err(e) = event_loop.run_app(&mut app)
        && let Some((ready, _)) = app.ready.take()
    {
        let _ = ready.send(Err(format!("the event loop: {e}")));
    }
}

/// One open window.
struct Slot {
    window: Arc<Window>,
    surface: softbuffer::Surface<Arc<Window>, Arc<Window>>,
    /// The last picture shown (redrawn on an expose).
    picture: Option<Picture>,
    /// The pointer, in window pixels, and the button held.
    pointer: Option<[f64; 2]>,
    held: Option<Button>,
}

impl Slot {
    /// Draws the last picture (black without one) and presents it.
    fn draw(&mut self) -> Result<(), String> {
        let size = self.window.inner_size();
        let (Some(w), Some(h)) = (NonZeroU32::new(size.width), NonZeroU32::new(size.height)) else {
            return Ok(());
        };
        self.surface
            .resize(w, h)
            .map_err(|e| format!("sizing the framebuffer: {e}"))?;
        let mut buffer = self
            .surface
            .buffer_mut()
            .map_err(|e| format!("the framebuffer: {e}"))?;
        buffer.fill(0);
        if let Some(p) = &self.picture {
            let (ox, oy) = picture_offset((size.width, size.height), (p.width, p.height));
            let ww = size.width as i64;
            for y in 0..p.height as i64 {
                let wy = y + oy;
                if wy < 0 || wy >= size.height as i64 {
                    continue;
                }
                let x0 = 0.max(-ox);
                let x1 = (p.width as i64).min(ww - ox);
                if x1 <= x0 {
                    continue;
                }
                let src = (y * p.width as i64 + x0) as usize;
                let dst = (wy * ww + x0 + ox) as usize;
                let n = (x1 - x0) as usize;
                buffer[dst..dst + n].copy_from_slice(&p.words[src..src + n]);
            }
        }
        buffer
            .present()
            .map_err(|e| format!("presenting the framebuffer: {e}"))
    }

    /// A window pixel in pixels of the picture.
    fn in_picture(&self, at: [f64; 2]) -> [f64; 2] {
        let size = self.window.inner_size();
        let (pw, ph) = self
            .picture
            .as_ref()
            .map_or((size.width, size.height), |p| (p.width, p.height));
        let (ox, oy) = picture_offset((size.width, size.height), (pw, ph));
        [at[0] - ox as f64, at[1] - oy as f64]
    }
}

/// Where the event loop says whether the windows opened: its proxy, or why not.
type Ready = SyncSender<Result<EventLoopProxy<Command>, String>>;

struct App {
    specs: Vec<WindowSpec>,
    slots: Vec<Slot>,
    /// Until the windows exist: whom to tell, and the proxy to hand over.
    ready: Option<(Ready, EventLoopProxy<Command>)>,
    input: Sender<(usize, Input)>,
    modifiers: ModifiersState,
}

impl App {
    fn open_all(&mut self, el: &ActiveEventLoop) -> Result<(), String> {
        for spec in &self.specs {
            let failed = |what: &str, e: &dyn std::fmt::Display| {
                format!("window {:?}: {what}: {e}", spec.title)
            };
            let mut attributes = Window::default_attributes()
                .with_title(spec.title.clone())
                .with_inner_size(PhysicalSize::new(spec.width.max(1), spec.height.max(1)))
                .with_position(PhysicalPosition::new(spec.x, spec.y))
                .with_resizable(false);
            if spec.fullscreen {
                // The monitor at the spec's corner (else the first): the window covers it,
                // borderless, with or without a window manager (display walls often run a
                // bare X server, where the fullscreen hint alone does nothing).
                let monitor = el
                    .available_monitors()
                    .find(|m| {
                        let (p, z) = (m.position(), m.size());
                        (p.x..p.x + z.width as i32).contains(&spec.x)
                            && (p.y..p.y + z.height as i32).contains(&spec.y)
                    })
                    .or_else(|| el.primary_monitor())
                    .or_else(|| el.available_monitors().next());
                attributes = attributes.with_decorations(false);
                if let Some(m) = monitor {
                    attributes = attributes
                        .with_inner_size(m.size())
                        .with_position(m.position())
                        .with_fullscreen(Some(Fullscreen::Borderless(Some(m))));
                }
            }
            let window = Arc::new(
                el.create_window(attributes)
                    .map_err(|e| failed("creating it", &e))?,
            );
            let context = softbuffer::Context::new(window.clone())
                .map_err(|e| failed("its framebuffer's display connection", &e))?;
            let surface = softbuffer::Surface::new(&context, window.clone())
                .map_err(|e| failed("its framebuffer", &e))?;
            self.slots.push(Slot {
                window,
                surface,
                picture: None,
                pointer: None,
                held: None,
            });
        }
        Ok(())
    }

    fn send(&self, window: usize, input: Input) {
        // Nobody listening (a rank that is not the master) is fine.
        let _ = self.input.send((window, input));
    }
}

impl ApplicationHandler<Command> for App {
    fn resumed(&mut self, el: &ActiveEventLoop) {
        let Some((ready, proxy)) = self.ready.take() else {
            return;
        };
        match self.open_all(el) {
            Ok(()) => {
                let _ = ready.send(Ok(proxy));
            }
            Err(why) => {
                let _ = ready.send(Err(why));
                el.exit();
            }
        }
    }

    fn user_event(&mut self, el: &ActiveEventLoop, command: Command) {
        match command {
            Command::Exit => el.exit(),
            Command::Show {
                window,
                picture,
                done,
            } => {
                let shown = match self.slots.get_mut(window) {
                    Some(slot) => {
                        slot.picture = Some(picture);
                        slot.draw()
                    }
                    None => Err(format!("no window {window}")),
                };
                let _ = done.send(shown);
            }
        }
    }

    fn window_event(&mut self, _el: &ActiveEventLoop, id: WindowId, event: WindowEvent) {
        let Some(i) = self.slots.iter().position(|s| s.window.id() == id) else {
            return;
        };
        match event {
            WindowEvent::RedrawRequested | WindowEvent::Resized(_) => {
                // An expose: the last picture again (an error shows at the next show).
                let _ = self.slots[i].draw();
            }
            // The close button, or the window destroyed under us (`xdotool windowclose`, a
            // window manager's kill): either way the window is no longer the user's.
            WindowEvent::CloseRequested | WindowEvent::Destroyed => self.send(i, Input::Close),
            WindowEvent::ModifiersChanged(m) => self.modifiers = m.state(),
            WindowEvent::CursorMoved { position, .. } => {
                let at = [position.x, position.y];
                let slot = &mut self.slots[i];
                let drag = match (slot.held, slot.pointer) {
                    (Some(button), Some(last)) if last != at => Some(Input::Drag {
                        button,
                        shift: self.modifiers.shift_key(),
                        ctrl: self.modifiers.control_key() || self.modifiers.alt_key(),
                        from: slot.in_picture(last),
                        to: slot.in_picture(at),
                    }),
                    _ => None,
                };
                slot.pointer = Some(at);
                if let Some(d) = drag {
                    self.send(i, d);
                }
            }
            WindowEvent::CursorLeft { .. } => self.slots[i].pointer = None,
            WindowEvent::MouseInput { state, button, .. } => {
                let button = match button {
                    MouseButton::Left => Button::Left,
                    MouseButton::Middle => Button::Middle,
                    MouseButton::Right => Button::Right,
                    _ => return,
                };
                let slot = &mut self.slots[i];
                slot.held = match state {
                    ElementState::Pressed => Some(button),
                    ElementState::Released if slot.held == Some(button) => None,
                    ElementState::Released => slot.held,
                };
            }
            WindowEvent::MouseWheel { delta, .. } => {
                let lines = match delta {
                    MouseScrollDelta::LineDelta(_, y) => y as f64,
                    // Pixels of a touchpad: about 40 to a line.
                    MouseScrollDelta::PixelDelta(p) => p.y / 40.0,
                };
                if lines != 0.0 {
                    self.send(i, Input::Wheel { lines });
                }
            }
            // Synthetic presses are winit's report of keys held when a window gains focus
            // (a key pressed just before the focus came would count twice).
            WindowEvent::KeyboardInput {
                event,
                is_synthetic: false,
                ..
            } if event.state == ElementState::Pressed => {
                let key = match &event.logical_key {
                    WinitKey::Named(NamedKey::ArrowLeft) => Key::Left,
                    WinitKey::Named(NamedKey::ArrowRight) => Key::Right,
                    WinitKey::Named(NamedKey::ArrowUp) => Key::Up,
                    WinitKey::Named(NamedKey::ArrowDown) => Key::Down,
                    WinitKey::Named(NamedKey::PageUp) => Key::PageUp,
                    WinitKey::Named(NamedKey::PageDown) => Key::PageDown,
                    WinitKey::Named(NamedKey::Escape) => Key::Escape,
                    WinitKey::Named(NamedKey::Space) => Key::Char(' '),
                    WinitKey::Character(s) => match s.chars().next() {
                        Some(c) => Key::Char(c),
                        None => return,
                    },
                    _ => return,
                };
                let shift = self.modifiers.shift_key();
                self.send(i, Input::Key { key, shift });
            }
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pictures_are_composited_over_black_as_0rgb_words() {
        let words = to_words(&[255, 128, 0, 255, 200, 100, 50, 0, 255, 255, 255, 128]);
        assert_eq!(words, [0x00ff_8000, 0, 0x0080_8080]);
    }

    #[test]
    fn a_picture_sits_centred_in_a_larger_window_and_is_cropped_by_a_smaller_one() {
        assert_eq!(picture_offset((1920, 1080), (1600, 1000)), (160, 40));
        assert_eq!(picture_offset((100, 100), (100, 100)), (0, 0));
        assert_eq!(picture_offset((100, 50), (120, 51)), (-10, 0));
    }
}
