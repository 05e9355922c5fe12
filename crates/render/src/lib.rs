//! CPU volume ray caster (see the renderer issue).
