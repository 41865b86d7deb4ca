"""Robot navigation data: one `Trajectory` type, format readers/writers, training samples, a synthetic world.

    trajectory   Trajectory (4 Hz poses, timestamps, frames), relative actions, 4 Hz resampling
    gnm, recon, rosbag   readers and writers of GNM folders, RECON HDF5, rosbag2 / ROS 1 bags
    image_codecs strict JPEG decoding (truncated files are errors), raw ROS images to RGB
    samples      latents encoded once per trajectory -> history/target training samples
    synth/       procedural worlds, vectorised ray caster, robot paths
    sources      one recording or dataset whatever its format; `DataSource` specs
    splits       dataset paths, held-out names, synthetic seed ranges
"""
