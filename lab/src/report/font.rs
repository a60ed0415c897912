//! The font plots are drawn with, embedded in the binary.
//!
//! plotters panics on text when no font is registered and a fresh machine may have no system fonts,
//! so DejaVu Sans (licence in `lab/assets/DejaVuSans-LICENSE.txt`) is compiled in and registered once.

use std::sync::OnceLock;

use plotters::style::FontStyle;

use super::ReportError;

/// DejaVu Sans, the bytes of `lab/assets/DejaVuSans.ttf`.
static DEJAVU_SANS: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

/// The font family name the plots ask for.
pub(crate) const FAMILY: &str = "sans-serif";

/// Registers the embedded font under the families plotters uses; later calls reuse the first outcome.
pub(crate) fn ensure_font() -> Result<(), ReportError> {
    static REGISTERED: OnceLock<Result<(), String>> = OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            // Other styles fall back to Normal, and "serif"/"monospace" are mapped too so no default can miss.
            for family in [FAMILY, "serif", "monospace"] {
                plotters::style::register_font(family, FontStyle::Normal, DEJAVU_SANS)
                    .map_err(|_| "the embedded DejaVu Sans font could not be parsed".to_string())?;
            }
            Ok(())
        })
        .clone()
        .map_err(ReportError::Plot)
}
