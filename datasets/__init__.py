"""Where captures come from: the PyBullet generator, poses, ground truth and file formats."""
