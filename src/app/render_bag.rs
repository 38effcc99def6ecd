//! The renderer's rosbag2 output: rendered frames as sensor_msgs/Image on /camera/image_raw and
//! sensor_msgs/CameraInfo on /camera/camera_info (MCAP), header stamps = log times = frame stamps.

/// Writes rendered frames as a rosbag2 (MCAP): sensor_msgs/Image on /camera/image_raw and
/// sensor_msgs/CameraInfo on /camera/camera_info, header stamps = log times = the frame stamps.
pub struct BagSink {
    writer: Option<crate::bag::RosbagWriter>,
}

impl BagSink {
    const IMAGE: &'static str = "/camera/image_raw";
    const INFO: &'static str = "/camera/camera_info";

    pub fn create(dir: &std::path::Path) -> anyhow::Result<Self> {
        // Replace a bag of a previous run (only if it holds nothing but our two files).
        if dir.exists() {
            let ours = std::fs::read_dir(dir)?.filter_map(|e| e.ok()).all(|e| {
                let n = e.file_name().to_string_lossy().into_owned();
                n == "metadata.yaml" || n == "bag_0.mcap"
            });
            anyhow::ensure!(
                ours,
                "{} exists and is not a bag written by `render`",
                dir.display()
            );
            std::fs::remove_dir_all(dir)?;
        }
        let mut w = crate::bag::RosbagWriter::create(dir, Default::default())?;
        w.add_topic(Self::IMAGE, "sensor_msgs/msg/Image", &[])?;
        w.add_topic(Self::INFO, "sensor_msgs/msg/CameraInfo", &[])?;
        Ok(Self { writer: Some(w) })
    }
}

impl crate::app::render::FrameSink for BagSink {
    fn frame(&mut self, f: &crate::app::render::RenderedFrame<'_>) -> anyhow::Result<()> {
        use crate::msgs;
        let w = self
            .writer
            .as_mut()
            .ok_or_else(|| anyhow::anyhow!("bag already finished"))?;
        let header = msgs::Header {
            stamp: msgs::Time::from_secs(f.stamp_s),
            frame_id: "camera_optical_frame".into(),
        };
        let image = msgs::Image {
            header: header.clone(),
            height: f.height,
            width: f.width,
            encoding: f.encoding.ros_name().into(),
            is_bigendian: 0,
            step: f.width * f.encoding.channels() as u32,
            data: f.data.to_vec(),
        };
        let ns = (f.stamp_s * 1e9).round() as i64;
        w.write_msg(Self::IMAGE, ns, &image)?;
        w.write_msg(
            Self::INFO,
            ns,
            &msgs::CameraInfo::from_intrinsics(header, f.intrinsics),
        )?;
        Ok(())
    }

    fn finish(&mut self) -> anyhow::Result<()> {
        if let Some(w) = self.writer.take() {
            w.finish()?;
        }
        Ok(())
    }
}
