//! Playback through the progressive frame loop over a real store: once a scene plays (its
//! time step moves by one), the next steps' context level and lens are prefetched, so the
//! frames of the steps being played find every render volume in memory — checked with the
//! frame service's cache counters, not with timing. A jump prefetches nothing ahead of it.
#![allow(clippy::unwrap_used)]

use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch};
use voltile_core::{Dims, Region, VoxelType};
use voltile_formats::synth::{SynthKind, SynthSpec, generator};
use voltile_protocol::{SceneState, ViewSpec, decode_frame};
use voltile_store::{ImportOptions, NoProgress, Store};
use voltile_view::{
    FrameLimits, FrameOut, FrameRequest, FrameService, StreamSettings, WorkPool, stream_frames,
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

fn misses(fs: &FrameService) -> u64 {
    fs.frame_cache_stats().misses
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_steps_of_a_playing_scene_are_served_from_memory() {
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
    // Context at level 1 (40³), the lens at level 0.
    let limits = FrameLimits {
        context_voxels: 40 * 40 * 40,
        lens_voxels: 32 * 32 * 32,
        volume_cache_bytes: 64 << 20,
    };
    let fs = Arc::new(FrameService::new(Arc::new(store.clone()), limits).unwrap());
    let i = store.info("w").unwrap();
    let mut st = SceneState::for_dataset(&i.name, i.dims, i.spacing, i.time_steps, i.value_range);
    st.lens = Some(Region::new([8, 8, 8], [40, 40, 40]));
    let ds = fs.open("test", "w").unwrap();
    let levels = fs.levels(ds.as_ref(), &st);
    let (ll, lr) = levels.lens.expect("a lens finer than the context");
    assert_eq!((levels.context, ll), (1, 0));

    let (tx, rx) = watch::channel(None);
    let (otx, mut orx) = mpsc::channel(1);
    let settings = StreamSettings {
        refine_after: Duration::from_millis(50),
        roam_budget_ms: 140.0,
        lens_histogram: None,
    };
    let pool = WorkPool::new("render", 2, Duration::from_secs(30));
    tokio::spawn(stream_frames(fs.clone(), pool, settings, rx, otx));
    let view = ViewSpec::new(64, 48);
    let show = |st: &SceneState, rev: u64| {
        tx.send(Some(FrameRequest {
            rev,
            state: Arc::new(st.clone()),
            view,
            continuous: false,
            at: Instant::now(),
        }))
        .unwrap();
    };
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
    // after the last one shown finish first, so that none lands after the cache is emptied.)
    let now = st.t;
    for k in 1..=3 {
        ready((now + k) % STEPS);
    }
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
