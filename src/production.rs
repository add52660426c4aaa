//! Production recipes (placeholder while written).
