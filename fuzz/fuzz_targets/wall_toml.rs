//! Fuzzes the wall file: parsing and validation (`parse_wall`), then the layout math every rank
//! runs on a valid wall (each tile's views and their frusta, the world-size check), which must not panic
//! whatever sizes, mullions and placements the file gives.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;
use voltile_cluster::parse_wall;
use voltile_core::camera::Camera;
use voltile_fuzz::LimitAlloc;
use voltile_view::render_view;

#[global_allocator]
static ALLOC: LimitAlloc = LimitAlloc;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(wall) = parse_wall(Path::new("wall.toml"), text) else {
        return;
    };
    for world in [1, 2, 8] {
        let _ = wall.check_world(world);
    }
    let camera = Camera::look_at([0.5, 0.5, 3.0], [0.5, 0.5, 0.5], [0.0, 1.0, 0.0]);
    for tile in &wall.tiles {
        for v in wall.views(tile) {
            let view = render_view(camera, &v.view);
            std::hint::black_box(&view);
        }
    }
});
