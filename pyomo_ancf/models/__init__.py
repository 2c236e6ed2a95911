"""Ready-made systems and problems from the papers (rigid SCARA, double integrator, ...)."""
