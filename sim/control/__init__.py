"""Controllers: the kinematic laws, the inner controllers, the kernel host loops."""
