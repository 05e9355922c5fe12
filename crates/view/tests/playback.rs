//! Playback through the progressive frame loop over a real store: once a scene plays (its
//! time step moves by one), the next steps' context level and lens are prefetched, so the
//! frames of the steps being played find every render volume in memory — checked with the
//! frame service's cache counters, not with timing. A jump prefetches nothing ahead of it.
#![allow(clippy::unwrap_used)]

use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch};
use voltile_core::AnyVolume;
use voltile_core::{Dims, Region, VoxelType};
use voltile_formats::synth::{SynthKind, SynthSpec, generator};
use voltile_protocol::{Playback, PlaybackMode, SceneState, ViewSpec, decode_frame};
use voltile_render::Quality;
use voltile_store::{ImportOptions, NoProgress, Store};
use voltile_view::{
    ContextLoad, DataSource, FrameLimits, FrameOut, FrameRequest, FrameService, SourceDataset,
    StreamSettings, ViewError, WorkPool, stream_frames,
};

const STEPS: u64 = 8;

/// Waits for the final (refined) frame of revision `rev`.
async fn final_frame(out: &mut mpsc::Receiver<FrameOut>, rev: u64) {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match tokio::time::timeout(left, out.recv()).await {
            Ok(Some(FrameOut::Frame(b))) => {
                let (h, _) = decode_frame(&b).unwrap();
                if h.rev == rev && h.refined {
                    return;
                }
            }
            Ok(Some(FrameOut::Text(t))) => assert!(!t.contains("\"error\""), "{t}"),
            Ok(None) => panic!("the frame loop ended"),
            Err(_) => panic!("no final frame of rev {rev} in time"),
        }
    }
}

/// The view every test shows.
fn view() -> ViewSpec {
    ViewSpec::new(64, 48)
}

/// One view's frame loop over `fs` (a roam budget of 140 ms, refinement after 50 ms of quiet,
/// `lens_wait` as given): a function that shows a state as revision `rev` (a discrete event),
/// and the loop's frames.
fn start_view(
    fs: &Arc<FrameService>,
    lens_wait: Option<Duration>,
) -> (impl Fn(&SceneState, u64), mpsc::Receiver<FrameOut>) {
    let (tx, rx) = watch::channel(None);
    let (otx, orx) = mpsc::channel(1);
    let settings = StreamSettings {
        refine_after: Duration::from_millis(50),
        roam_budget_ms: 140.0,
        lens_histogram: None,
        lens_wait,
    };
    let pool = WorkPool::new("render", 2, Duration::from_secs(30));
    tokio::spawn(stream_frames(fs.clone(), pool, settings, rx, otx));
    let show = move |st: &SceneState, rev: u64| {
        tx.send(Some(FrameRequest {
            rev,
            state: Arc::new(st.clone()),
            view: view(),
            continuous: false,
            at: Instant::now(),
        }))
        .unwrap();
    };
    (show, orx)
}

fn misses(fs: &FrameService) -> u64 {
    fs.frame_cache_stats().misses
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_steps_of_a_playing_scene_are_served_from_memory() {
    let (_root, store) = series();
    // Context at level 1 (40³), the lens at level 0.
    let fs = Arc::new(FrameService::new(Arc::new(store.clone()), LIMITS).unwrap());
    let mut st = lensed(&store, 0, Playback::default());
    let ds = fs.open("test", "w").unwrap();
    let levels = fs.levels(ds.as_ref(), &st);
    let (ll, lr) = levels.lens.expect("a lens finer than the context");
    assert_eq!((levels.context, ll), (1, 0));

    let (show, mut orx) = start_view(&fs, None);
    // Both of a step's volumes are in memory (the prefetch's work), waiting at most 60 s.
    let ready = |t: u64| {
        let deadline = Instant::now() + Duration::from_secs(60);
        while fs.cached(ds.as_ref(), 1, t, None).is_none()
            || fs.cached(ds.as_ref(), ll, t, Some(lr)).is_none()
        {
            assert!(Instant::now() < deadline, "step {t} was never prefetched");
            std::thread::sleep(Duration::from_millis(10));
        }
    };

    // Step 0, then 1: the first frames read their volumes themselves.
    let mut rev = 0;
    for t in [0, 1] {
        st.t = t;
        rev += 1;
        show(&st, rev);
        final_frame(&mut orx, rev).await;
    }
    assert!(misses(&fs) >= 4, "{:?}", fs.frame_cache_stats());
    // Playing on, round the end of the series: every step was prefetched before it is shown,
    // and its frames load nothing.
    for k in 2..STEPS + 3 {
        let t = k % STEPS;
        ready(t);
        let before = fs.frame_cache_stats();
        st.t = t;
        rev += 1;
        show(&st, rev);
        final_frame(&mut orx, rev).await;
        let after = fs.frame_cache_stats();
        assert_eq!(
            after.misses, before.misses,
            "step {t}: {before:?} → {after:?}"
        );
        assert!(after.hits > before.hits, "step {t}: {before:?} → {after:?}");
    }
    // A jump is not playback: nothing after it is prefetched. (The prefetches of the steps
    // after the last one shown finish first, and every one queued before, so that none lands
    // after the cache is emptied: on a loaded machine the queue lags behind the frames, and an
    // old one from step 6 would still want steps 7, 0 and 1 once the view is back at 6.)
    let now = st.t;
    for k in 1..=3 {
        ready((now + k) % STEPS);
    }
    fs.wait_for_queued_prefetches();
    let jump = (now + 4) % STEPS;
    fs.volumes().forget("w");
    st.t = jump;
    rev += 1;
    show(&st, rev);
    final_frame(&mut orx, rev).await;
    std::thread::sleep(Duration::from_millis(500));
    for t in 0..STEPS {
        let cached = fs.cached(ds.as_ref(), 1, t, None).is_some();
        assert_eq!(cached, t == jump, "step {t} after a jump to {jump}");
    }
}

/// A store whose reads take `delay` each and are counted: a slow link, for the complete-frame
/// test.
struct Slowed {
    store: Store,
    delay: Duration,
    reads: Arc<std::sync::atomic::AtomicU64>,
}

struct SlowedDataset {
    inner: Arc<dyn SourceDataset>,
    delay: Duration,
    reads: Arc<std::sync::atomic::AtomicU64>,
}

impl DataSource for Slowed {
    fn open(&self, dataset: &str) -> Result<Arc<dyn SourceDataset>, ViewError> {
        Ok(Arc::new(SlowedDataset {
            inner: DataSource::open(&self.store, dataset)?,
            delay: self.delay,
            reads: self.reads.clone(),
        }))
    }
}

impl SourceDataset for SlowedDataset {
    fn info(&self) -> &voltile_store::DatasetInfo {
        self.inner.info()
    }
    fn read(&self, level: usize, t: u64, region: &Region) -> Result<AnyVolume, ViewError> {
        std::thread::sleep(self.delay);
        self.reads.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        self.inner.read(level, t, region)
    }
    fn generation(&self) -> String {
        self.inner.generation()
    }
}

/// A store with one time series `w` (80³ f32 × 8, chunks of 16), and a state of it with a
/// lens, at step `t`, whose context is level 1 and lens level 0 under `LIMITS`.
fn series() -> (tempfile::TempDir, Store) {
    let root = tempfile::tempdir().unwrap();
    let store = Store::open(root.path()).unwrap();
    let mut spec = SynthSpec::new(SynthKind::Wave, Dims::new(80, 80, 80), VoxelType::F32);
    spec.steps = STEPS;
    let opts = ImportOptions {
        chunk: 16,
        ..ImportOptions::default()
    };
    store
        .import("w", generator(&spec).unwrap().as_mut(), &opts, &NoProgress)
        .unwrap();
    (root, store)
}

const LIMITS: FrameLimits = FrameLimits {
    context_voxels: 40 * 40 * 40,
    lens_voxels: 32 * 32 * 32,
    volume_cache_bytes: 64 << 20,
    context_load: ContextLoad::Whole,
};

fn lensed(store: &Store, t: u64, playback: Playback) -> SceneState {
    let i = store.info("w").unwrap();
    let mut st = SceneState::for_dataset(&i.name, i.dims, i.spacing, i.time_steps, i.value_range);
    st.lens = Some(Region::new([8, 8, 8], [40, 40, 40]));
    st.t = t;
    st.playback = playback;
    st
}

fn draw(fs: &FrameService, st: &SceneState) -> voltile_view::Drawn {
    fs.draw(st, &view(), None, |_| Quality::default()).unwrap()
}

/// Fixed-rate playback draws what is loaded: exactly the frames whose lens was not in memory
/// are incomplete, and those look as the scene without a lens does; once the lens is loaded
/// the frame is complete and looks as a complete-mode frame does.
#[test]
fn fixed_rate_frames_are_incomplete_exactly_when_the_lens_is_missing() {
    let (_root, store) = series();
    let fs = FrameService::new(Arc::new(store.clone()), LIMITS).unwrap();
    let fixed = Playback {
        playing: true,
        mode: PlaybackMode::FixedRate,
        ..Playback::default()
    };
    let ds = fs.open("test", "w").unwrap();
    for t in 0..3 {
        let st = lensed(&store, t, fixed);
        let (ll, lr) = fs.levels(ds.as_ref(), &st).lens.unwrap();
        let missing = draw(&fs, &st);
        assert!(!missing.complete, "step {t}: the lens was not loaded");
        assert_eq!(missing.levels.lens, None);
        let mut no_lens = st.clone();
        no_lens.lens = None;
        no_lens.playback = Playback::default();
        assert_eq!(
            missing.frame.pixels,
            draw(&fs, &no_lens).frame.pixels,
            "step {t}"
        );
        // Load the lens (as the time prefetch does): now the frame is whole.
        fs.volume(ds.as_ref(), ll, t, Some(lr)).unwrap();
        let whole = draw(&fs, &st);
        assert!(whole.complete, "step {t}");
        assert_eq!(whole.levels.lens, Some((ll, lr)));
        let mut complete_mode = st.clone();
        complete_mode.playback.mode = PlaybackMode::Complete;
        assert_eq!(whole.frame.pixels, draw(&fs, &complete_mode).frame.pixels);
    }
    // Paused, a fixed-rate scene loads what it shows.
    let mut paused = lensed(&store, 5, fixed);
    paused.playback.playing = false;
    assert!(draw(&fs, &paused).complete);
}

/// Complete-frame playback over a slow source: no frame is drawn before every volume of its
/// step is read — the frame reads them itself (counted), is complete, and equals the frame of
/// a service whose data came at once.
#[test]
fn complete_frames_wait_for_every_volume_of_their_step() {
    let (_root, store) = series();
    let reads = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let slow = Slowed {
        store: store.clone(),
        delay: Duration::from_millis(30),
        reads: reads.clone(),
    };
    let fs = FrameService::new(Arc::new(slow), LIMITS).unwrap();
    let quick = FrameService::new(Arc::new(store.clone()), LIMITS).unwrap();
    let playing = Playback {
        playing: true,
        ..Playback::default()
    };
    for t in 0..3 {
        let st = lensed(&store, t, playing);
        let before = reads.load(std::sync::atomic::Ordering::SeqCst);
        let d = draw(&fs, &st);
        assert_eq!(
            reads.load(std::sync::atomic::Ordering::SeqCst) - before,
            2,
            "step {t}: the context and the lens were read before the frame"
        );
        assert!(d.complete && d.levels.lens.is_some(), "step {t}");
        assert_eq!(d.frame.pixels, draw(&quick, &st).frame.pixels, "step {t}");
    }
}

/// A store on a slow link: reads of level 0 (the lens) block until the test opens the gate;
/// the others come at once. Keeps the level-0 regions read and the most reads at once.
struct Gated {
    store: Store,
    gate: Arc<Gate>,
}

#[derive(Default)]
struct Gate {
    open: std::sync::Mutex<bool>,
    /// Reads let through while the gate is shut ([`Gate::allow`]).
    passes: std::sync::Mutex<u64>,
    opened: std::sync::Condvar,
    running: std::sync::atomic::AtomicU64,
    most: std::sync::atomic::AtomicU64,
    read: std::sync::Mutex<Vec<Region>>,
}

impl Gate {
    fn set(&self, open: bool) {
        *self.open.lock().unwrap() = open;
        self.opened.notify_all();
    }
    /// Lets `n` more reads through while the gate is shut.
    fn allow(&self, n: u64) {
        let _open = self.open.lock().unwrap();
        *self.passes.lock().unwrap() += n;
        self.opened.notify_all();
    }
    fn pass(&self, region: Region) {
        use std::sync::atomic::Ordering::SeqCst;
        let now = self.running.fetch_add(1, SeqCst) + 1;
        self.most.fetch_max(now, SeqCst);
        self.read.lock().unwrap().push(region);
        let mut open = self.open.lock().unwrap();
        loop {
            if *open {
                break;
            }
            let mut passes = self.passes.lock().unwrap();
            if *passes > 0 {
                *passes -= 1;
                break;
            }
            drop(passes);
            let (o, timeout) = self
                .opened
                .wait_timeout(open, Duration::from_secs(60))
                .unwrap();
            open = o;
            assert!(!timeout.timed_out(), "the gate stayed shut");
        }
        self.running.fetch_sub(1, SeqCst);
    }
}

struct GatedDataset {
    inner: Arc<dyn SourceDataset>,
    gate: Arc<Gate>,
}

impl DataSource for Gated {
    fn open(&self, dataset: &str) -> Result<Arc<dyn SourceDataset>, ViewError> {
        Ok(Arc::new(GatedDataset {
            inner: DataSource::open(&self.store, dataset)?,
            gate: self.gate.clone(),
        }))
    }
}

impl SourceDataset for GatedDataset {
    fn info(&self) -> &voltile_store::DatasetInfo {
        self.inner.info()
    }
    fn read(&self, level: usize, t: u64, region: &Region) -> Result<AnyVolume, ViewError> {
        if level == 0 {
            self.gate.pass(*region);
        }
        self.inner.read(level, t, region)
    }
    fn generation(&self) -> String {
        self.inner.generation()
    }
}

/// A slow link: the series behind a [`Gated`] store (its gate shut), the frame service over
/// it, and a service over the same store without the gate (the truth).
fn slow_link() -> (
    tempfile::TempDir,
    Store,
    Arc<Gate>,
    Arc<FrameService>,
    FrameService,
) {
    let (root, store) = series();
    let gate = Arc::new(Gate::default());
    let gated = Gated {
        store: store.clone(),
        gate: gate.clone(),
    };
    let fs = Arc::new(FrameService::new(Arc::new(gated), LIMITS).unwrap());
    let quick = FrameService::new(Arc::new(store.clone()), LIMITS).unwrap();
    (root, store, gate, fs, quick)
}

/// The final frame of `state` from `fs` as the loop sends it: full quality, PNG.
fn final_png(fs: &FrameService, st: &SceneState) -> Vec<u8> {
    fs.render(st, &view(), |_| {
        (
            Quality {
                image_scale: st.quality.image_scale,
                samples_per_voxel: st.quality.samples_per_voxel,
            },
            voltile_protocol::FrameFormat::Png,
        )
    })
    .unwrap()
    .image
}

/// The next frame of revision `rev` (earlier revisions' frames are skipped).
async fn next_frame(
    out: &mut mpsc::Receiver<FrameOut>,
    rev: u64,
) -> (voltile_protocol::FrameHeader, Vec<u8>) {
    loop {
        match tokio::time::timeout(Duration::from_secs(60), out.recv()).await {
            Ok(Some(FrameOut::Frame(b))) => {
                let (h, img) = decode_frame(&b).unwrap();
                if h.rev == rev {
                    return (h, img.to_vec());
                }
            }
            Ok(Some(FrameOut::Text(t))) => assert!(!t.contains("\"error\""), "{t}"),
            Ok(None) => panic!("the frame loop ended"),
            Err(_) => panic!("no frame of rev {rev} in time"),
        }
    }
}

/// With `lens_wait`, a frame whose lens is stuck on a slow link goes out without it, marked
/// incomplete — while the read is still blocked, so it did not wait for it — and the complete
/// frame, equal to the frame of a store without delay, follows once the read is let through.
/// Lens moves while a read is blocked start no second read (one at a time per view), and the
/// read of a lens the view has moved away from stops after the slab it was in.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frame_on_a_slow_link_shows_the_context_until_the_lens_arrives() {
    use std::sync::atomic::Ordering::SeqCst;
    let (_root, store, gate, fs, quick) = slow_link();
    let (show, mut orx) = start_view(&fs, Some(Duration::from_millis(20)));
    let mut st = lensed(&store, 0, Playback::default());
    st.quality.adaptive = false;
    let full = |st: &SceneState| final_png(&quick, st);

    show(&st, 1);
    let (h, _) = next_frame(&mut orx, 1).await;
    assert!(!h.complete && h.lens_level.is_none() && !h.refined, "{h:?}");
    assert_eq!(
        gate.running.load(SeqCst),
        1,
        "the lens read is still blocked"
    );
    gate.set(true);
    let (h, img) = next_frame(&mut orx, 1).await;
    assert!(h.complete && h.refined && h.lens_level == Some(0), "{h:?}");
    assert!(
        img == full(&st),
        "the complete frame differs from the quick store's"
    );
    let first: Vec<Region> = gate.read.lock().unwrap().clone();
    let mut once = first.clone();
    once.dedup();
    assert_eq!(
        once, first,
        "the frame used the background read, slab by slab"
    );
    assert!(first.iter().all(|r| r.min[0] == 8), "{first:?}");

    // Two moves while the first read is blocked: still one read at a time. (The lens changes
    // size, so that no next-position prefetch reads beside the loop.)
    gate.set(false);
    st.lens = Some(Region::new([16, 8, 8], [46, 38, 38]));
    show(&st, 2);
    let (h, _) = next_frame(&mut orx, 2).await;
    assert!(!h.complete, "{h:?}");
    st.lens = Some(Region::new([24, 8, 8], [52, 36, 36]));
    show(&st, 3);
    let (h, _) = next_frame(&mut orx, 3).await;
    assert!(!h.complete, "{h:?}");
    assert_eq!(gate.most.load(SeqCst), 1);
    gate.set(true);
    loop {
        let (h, img) = next_frame(&mut orx, 3).await;
        if h.complete {
            assert!(h.refined && h.lens_level == Some(0), "{h:?}");
            assert!(img == full(&st));
            break;
        }
    }
    assert_eq!(gate.most.load(SeqCst), 1, "never two lens reads at once");
    let read = gate.read.lock().unwrap().clone();
    let of = |x0: u64| read.iter().filter(|r| r.min[0] == x0).count();
    assert_eq!(
        of(16),
        1,
        "rev 2's lens was dropped after its first slab: {read:?}"
    );
    // Rev 3's lens (28 deep from z = 8, chunks of 16): slabs 8..16, 16..32, 32..36.
    assert_eq!(of(24), 3, "rev 3's lens was read whole: {read:?}");
}

/// On a slow link a lens arrives slab by slab from its middle out, and the frames meanwhile
/// show what has arrived in front of the coarser context: with one slab let through, the
/// middle one (z 16..32 of the lens's 8..40, chunks of 16) is read first, and an incomplete
/// frame follows that equals a quick store's frame of the scene with its lens cut to that
/// slab; the complete frame, once the rest is let through, equals the quick store's frame of
/// the whole lens.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lens_on_a_slow_link_arrives_from_its_middle_out_and_frames_show_what_arrived() {
    let (_root, store, gate, fs, quick) = slow_link();
    let (show, mut orx) = start_view(&fs, Some(Duration::from_millis(20)));
    let mut st = lensed(&store, 0, Playback::default());
    st.quality.adaptive = false;
    let png = |st: &SceneState| final_png(&quick, st);
    gate.allow(1);
    show(&st, 1);
    let (h, img) = loop {
        let (h, img) = next_frame(&mut orx, 1).await;
        assert!(!h.complete, "one slab of three cannot make the lens: {h:?}");
        if h.lens_level.is_some() {
            break (h, img);
        }
    };
    assert_eq!(h.lens_level, Some(0));
    assert_eq!(h.format, voltile_protocol::FrameFormat::Png);
    let read = gate.read.lock().unwrap().clone();
    assert_eq!(
        read.len(),
        2,
        "one slab read, the next one blocked: {read:?}"
    );
    assert_eq!((read[0].min[2], read[0].max[2]), (16, 32), "{read:?}");
    let mut cut = st.clone();
    cut.lens = Some(Region::new([8, 8, 16], [40, 40, 32]));
    assert!(
        img == png(&cut),
        "the frame shows the slab that arrived as its lens"
    );
    assert!(img != png(&st), "not the whole lens yet");
    let mut none = st.clone();
    none.lens = None;
    assert!(img != png(&none), "more than the context alone");

    gate.set(true);
    loop {
        let (h, img) = next_frame(&mut orx, 1).await;
        if h.complete {
            assert!(h.refined && h.lens_level == Some(0), "{h:?}");
            assert!(img == png(&st), "the complete frame is the whole lens's");
            break;
        }
    }
}

/// A frame that needs a volume a prefetch is half-way through reading waits for the prefetch
/// — which stops yielding to other frames while it is waited for — instead of reading it
/// again: every lens voxel is read once, and the frame looks as a fresh service's does.
/// (Before, the prefetch read privately: a frame asking meanwhile read the whole lens itself
/// and the prefetch's slabs were thrown away, so back-to-back playback read each step twice.)
#[test]
fn a_frame_waits_for_the_prefetch_of_its_volume_instead_of_reading_it_again() {
    let (_root, store, gate, fs, _quick) = slow_link();
    let st = lensed(&store, 1, Playback::default());
    let lens = st.lens.unwrap();

    // The prefetch of step 1: its context, then its lens slab by slab (z 8..16, 16..32,
    // 32..40); the first lens slab blocks on the slow link.
    let (fs2, st2) = (fs.clone(), st.clone());
    let prefetch = std::thread::spawn(move || fs2.prefetch_steps(&st2, &[1], &|_| true));
    let deadline = Instant::now() + Duration::from_secs(60);
    while gate.read.lock().unwrap().is_empty() {
        assert!(
            Instant::now() < deadline,
            "the prefetch never reached the lens"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    // Another view's frame is in progress: the prefetch yields before its next slab.
    let busy = fs.gate().enter();
    gate.set(true);
    while fs.gate().yields() == 0 {
        assert!(
            Instant::now() < deadline,
            "the prefetch did not yield to the frame"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    // This view's frame needs the lens now.
    let (tx, rx) = std::sync::mpsc::channel();
    let (fs3, st3) = (fs.clone(), st.clone());
    std::thread::spawn(move || tx.send(draw(&fs3, &st3)).unwrap());
    let drawn = rx
        .recv_timeout(Duration::from_secs(60))
        .expect("the frame waited for the yielding prefetch (or read nothing)");
    drop(busy);
    assert_eq!(
        prefetch.join().unwrap().unwrap(),
        2,
        "context and lens built"
    );

    let read = gate.read.lock().unwrap().clone();
    let voxels: u64 = read.iter().map(|r| r.voxels()).sum();
    assert!(
        read.iter().all(|r| r.intersect(&lens) == *r),
        "only the lens is read at level 0: {read:?}"
    );
    assert_eq!(voxels, lens.voxels(), "each lens voxel read once: {read:?}");
    assert_eq!(drawn.levels.lens.map(|(l, _)| l), Some(0));
    let quick = FrameService::new(Arc::new(store.clone()), LIMITS).unwrap();
    assert!(
        drawn.frame.pixels == draw(&quick, &st).frame.pixels,
        "the frame differs from a fresh service's"
    );
}
