"""Physics building blocks: smoothing kernels and SPH operators."""
