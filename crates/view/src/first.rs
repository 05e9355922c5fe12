//! The state a new scene of a stored dataset starts from: the same for a new viewer scene, a
//! dataset switch and `voltile render` without `--tf`, so they all show the same first picture.

use voltile_core::camera::Camera;
use voltile_protocol::SceneState;
use voltile_store::{Dataset, DatasetInfo};

/// [`SceneState::for_dataset`] (the front camera, the centred lens) with the dataset's first
/// look ([`voltile_ops::first_look`]: a transfer function computed from its histograms, and
/// shading for CT) in place of the grayscale ramp.
pub fn first_state(ds: &Dataset) -> SceneState {
    let info = ds.info();
    let mut s = SceneState::for_dataset(
        &info.name,
        info.dims,
        info.spacing,
        info.time_steps,
        info.value_range,
    );
    let look = voltile_ops::first_look(ds);
    tracing::debug!(dataset = %info.name, rule = ?look.rule, "first look");
    s.tf = look.tf;
    s.shading = look.shading;
    s.camera = first_camera(info);
    s
}

/// The camera a new scene of a dataset starts with (and `reset-camera` goes back to): in front
/// of the patient and superior up, whatever the storage order, when the dataset says where that
/// is; else the front of the volume's box. Mirrored when the dataset's axes are left-handed in
/// physical space, so that the picture is the object as it is, not its mirror image.
pub fn first_camera(info: &DatasetInfo) -> Camera {
    let space = &info.space;
    let ras: Option<[[f64; 3]; 3]> = (0..3)
        .map(|j| space.ras_direction(j))
        .collect::<Option<Vec<_>>>()
        .map(|cols| std::array::from_fn(|i| std::array::from_fn(|j| cols[j][i])));
    Camera {
        mirror: space.is_left_handed(),
        ..voltile_protocol::front_camera(info.dims, info.spacing, ras)
    }
}
