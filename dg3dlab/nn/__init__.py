"""Neural building blocks shared by the VAE and the refiner: Fourier point embeddings and the
attention blocks (self, cross, and the local cross-attention of the classroom VAE's decoder)."""
