"""Expert demonstrations for the visuomotor policy: recording, LeRobot export and dataset QA."""
