"""The synthetic egocentric driving world: the default data, since HEV-I cannot be obtained here.

Every video is a drive at 10 Hz that cruises, approaches an intersection (a deceleration that
looks alike for every manoeuvre) and then goes straight, turns left, turns right, stops and goes,
or slows down, so one observed second admits several futures. Other vehicles (lead, oncoming,
crossing, turning, parked) are 3D boxes seen through a pinhole camera; the lead car drives the
ego's own route ahead of it, crossing cars yield while the ego enters the intersection and
oncoming cars brake while it turns left across them, so their image motion depends on the ego's
future. IMU odometry is the true speed and yaw rate plus small noise; ORB-style odometry is
monocular (unit translation), with rotation noise and association spikes. Flow is the image
motion field of each box region on a 5 x 5 grid, plus noise, or OpenCV flow on rendered frames.

Modules, in the order the data flows: ``config`` (settings), ``dynamics`` (who moves how),
``camera`` (projection), ``sensors`` (odometry and motion field), ``world`` (assembly into
recordings), ``render`` (frames), ``generate`` (the world as a dataset), ``demo`` (one video as
a user brings it: video file, tracks CSV, IMU CSV).
"""
