//! Speed/quality control: the progressive sequence (a fast first frame, then refinements up to
//! full quality, the seed's "automatic progressive refinement" when the user lets go) and an
//! adaptive controller that picks the quality for a target frame time from the measured cost of
//! recent frames.

use crate::scene::Quality;

/// Qualities to render in turn after interaction stops: quarter then half resolution at low
/// sampling, then full resolution at `full`'s sampling. Ends with `full`; no duplicates.
pub fn progressive_sequence(full: Quality) -> Vec<Quality> {
    let spv = full.samples_per_voxel;
    let mut out: Vec<Quality> = Vec::new();
    for q in [
        Quality {
            image_scale: 0.25,
            samples_per_voxel: (0.5f32).min(spv),
        },
        Quality {
            image_scale: 0.5,
            samples_per_voxel: (1.0f32).min(spv),
        },
        full,
    ] {
        let q = Quality {
            image_scale: q.image_scale.min(full.image_scale),
            ..q
        };
        if out.last().is_none_or(|l| l.cost() < q.cost()) {
            out.push(q);
        }
    }
    out
}

/// Chooses a quality so that frames take about `target_seconds`, from an exponential average of
/// the measured seconds per unit of [`Quality::cost`].
#[derive(Debug, Clone)]
pub struct AdaptiveQuality {
    pub target_seconds: f64,
    /// The best quality ever chosen.
    pub max: Quality,
    /// Seconds per unit cost (cost 1 = full resolution, 1 sample per voxel), once measured.
    seconds_per_cost: Option<f64>,
    /// Weight of the newest measurement.
    pub smoothing: f64,
}

impl AdaptiveQuality {
    pub fn new(target_seconds: f64, max: Quality) -> AdaptiveQuality {
        AdaptiveQuality {
            target_seconds,
            max,
            seconds_per_cost: None,
            smoothing: 0.3,
        }
    }

    /// The controller in `slot` (made there on first use) aimed at `target_seconds`, with
    /// `max` its best quality: a view's controller whose scene may change both between frames.
    pub fn retarget(
        slot: &mut Option<AdaptiveQuality>,
        target_seconds: f64,
        max: Quality,
    ) -> &mut AdaptiveQuality {
        let a = slot.get_or_insert_with(|| AdaptiveQuality::new(target_seconds, max));
        a.target_seconds = target_seconds;
        a.max = max;
        a
    }

    /// Records a rendered frame's quality and wall time.
    pub fn record(&mut self, q: Quality, seconds: f64) {
        let c = q.cost();
        if !(c > 0.0 && seconds.is_finite() && seconds >= 0.0) {
            return;
        }
        let m = seconds / c;
        self.seconds_per_cost = Some(match self.seconds_per_cost {
            None => m,
            Some(old) => old + self.smoothing * (m - old),
        });
    }

    /// The estimated seconds of a frame at `q` (None before any measurement).
    pub fn predict(&self, q: Quality) -> Option<f64> {
        self.seconds_per_cost.map(|s| s * q.cost())
    }

    /// The highest quality on a fixed ladder whose predicted time fits the target. Before any
    /// measurement, a cheap start (half resolution, 1 sample per voxel).
    pub fn choose(&self) -> Quality {
        let ladder = [
            (0.25f32, 0.5f32),
            (0.33, 0.5),
            (0.5, 0.5),
            (0.5, 1.0),
            (0.7, 1.0),
            (1.0, 1.0),
            (1.0, 2.0),
            (1.0, 4.0),
            (1.0, 8.0),
        ];
        let cap = |q: Quality| Quality {
            image_scale: q.image_scale.min(self.max.image_scale),
            samples_per_voxel: q.samples_per_voxel.min(self.max.samples_per_voxel),
        };
        let Some(spc) = self.seconds_per_cost else {
            return cap(Quality {
                image_scale: 0.5,
                samples_per_voxel: 1.0,
            });
        };
        let mut best = cap(Quality {
            image_scale: ladder[0].0,
            samples_per_voxel: ladder[0].1,
        });
        for (s, n) in ladder {
            let q = cap(Quality {
                image_scale: s,
                samples_per_voxel: n,
            });
            if spc * q.cost() <= self.target_seconds && q.cost() >= best.cost() {
                best = q;
            }
        }
        best
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn progressive_sequence_rises_to_full() {
        let full = Quality {
            image_scale: 1.0,
            samples_per_voxel: 2.0,
        };
        let s = progressive_sequence(full);
        assert_eq!(s.last(), Some(&full));
        assert!(s.windows(2).all(|w| w[0].cost() < w[1].cost()));
        assert_eq!(s.len(), 3);
        let low = Quality {
            image_scale: 0.25,
            samples_per_voxel: 0.5,
        };
        assert_eq!(progressive_sequence(low), vec![low]);
    }

    #[test]
    fn adaptive_controller_tracks_the_target() {
        let mut a = AdaptiveQuality::new(
            0.04,
            Quality {
                image_scale: 1.0,
                samples_per_voxel: 8.0,
            },
        );
        assert_eq!(a.choose().image_scale, 0.5);
        // Simulated renderer: 0.1 s per unit cost. Target 0.04 s → cost ≤ 0.4.
        for _ in 0..10 {
            let q = a.choose();
            a.record(q, 0.1 * q.cost());
        }
        let q = a.choose();
        assert!(q.cost() <= 0.4 + 1e-9, "{q:?}");
        assert!(q.cost() >= 0.25 - 1e-9, "{q:?}");
        // A machine 10× faster → higher quality.
        for _ in 0..30 {
            let q = a.choose();
            a.record(q, 0.01 * q.cost());
        }
        assert!(a.choose().cost() >= 2.0 - 1e-9, "{:?}", a.choose());
        assert!((a.predict(Quality::default()).unwrap() - 0.01).abs() < 1e-3);
    }
}
