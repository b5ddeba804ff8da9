"""The paper's experiments (§4) at classroom scale: the image metric (Fréchet distance over
20-view renders, with HOG or Inception features), the ablation suite of Table 2 and its report; the
out-of-family meshes and the calibration of ``refine``'s out-of-distribution score."""
