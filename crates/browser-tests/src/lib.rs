//! `voltile-browser-tests` owns the end-to-end tests of the browser viewer (`web/index.html`)
//! and the transfer-function editor (`web/tf.html`): `tests/browser.rs` starts the server
//! in-process over a generated dataset, drives headless Chromium through chromedriver
//! (WebDriver, via `fantoccini`) and checks what the pages draw. The library itself is empty.
