"""The preprocess service: LidarScan (raw, staggered) -> Frame (model input, vehicle frame), per sensor."""
