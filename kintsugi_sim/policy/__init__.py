"""The visuomotor policy (LeRobot conventions), its training and closed-loop evaluation."""
