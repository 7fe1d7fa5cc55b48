//! PNG figures like the thesis' (plotters).
