"""Robot navigation data: one `Trajectory` type, format readers/writers, training samples, a synthetic world.

    trajectory   Trajectory (4 Hz poses, timestamps, frames), relative actions, 4 Hz resampling
    gnm, recon, rosbag   readers and writers of GNM folders, RECON HDF5, rosbag2 / ROS 1 bags
    jpeg         strict JPEG decoding (truncated files are errors)
    samples      latents encoded once per trajectory -> history/target training samples
    synth/       procedural worlds, vectorised ray caster, robot paths
    commands     `nwm data ...`
"""
