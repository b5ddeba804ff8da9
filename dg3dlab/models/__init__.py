"""Neural models: Fourier embedding, attention blocks, and the VecSet VAE (the paper's state space)."""
