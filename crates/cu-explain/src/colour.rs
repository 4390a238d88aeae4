//! Colour scales shared by the figures (`plots`) and the rerun recording: linear
//! interpolation through equally spaced stops.

/// Viridis, low to high (the IoU and point-height scales).
pub const VIRIDIS: [[u8; 3]; 5] = [
    [68, 1, 84],
    [59, 82, 139],
    [33, 145, 140],
    [94, 201, 98],
    [253, 231, 37],
];

/// The corner-uncertainty scale of the figures: dark blue (low) to dark red (high).
pub const UNCERTAINTY: [[u8; 3]; 6] = [
    [0, 0, 140],
    [0, 70, 255],
    [0, 200, 230],
    [250, 200, 0],
    [240, 40, 20],
    [130, 0, 0],
];

/// Blue (low) to red (high), through pale yellow (the recording's corner uncertainty).
pub const BLUE_RED: [[u8; 3]; 3] = [[49, 54, 149], [255, 255, 191], [215, 25, 28]];

/// The colour at `t` of the scale through `stops` (equally spaced; at least one), `t`
/// clamped to [0, 1] and a non-finite `t` taken as 0.
///
/// ```
/// use cu_explain::colour::{BLUE_RED, ramp};
/// assert_eq!(ramp(&BLUE_RED, 0.0), [49, 54, 149]);
/// assert_eq!(ramp(&BLUE_RED, 0.5), [255, 255, 191]);
/// assert_eq!(ramp(&BLUE_RED, 7.0), [215, 25, 28]);
/// assert_eq!(ramp(&BLUE_RED, f64::NAN), [49, 54, 149]);
/// assert_eq!(ramp(&[[10, 20, 30]], 0.7), [10, 20, 30]);
/// ```
pub fn ramp(stops: &[[u8; 3]], t: f64) -> [u8; 3] {
    let Some(n) = stops.len().checked_sub(1) else {
        return [0, 0, 0];
    };
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * n as f64;
    let i = (x.floor() as usize).min(n.saturating_sub(1));
    let f = x - i as f64;
    std::array::from_fn(|k| {
        let (a, b) = (f64::from(stops[i][k]), f64::from(stops[(i + 1).min(n)][k]));
        (a + (b - a) * f).round() as u8
    })
}
