#pragma once
// Picture helpers shared by `hullcap studio` and `hullcap render`: YUYV to
// OpenCV images, mask outlines, contact sheets, PNG writing with errors.

#include <opencv2/core.hpp>
#include <cstdint>
#include <string>
#include <vector>

#include "hullcap/core/result.hpp"

namespace hullcap::tools {

// YUYV (BT.601 limited range, rows without padding) -> BGR.
cv::Mat yuyv_to_bgr(const std::uint8_t* yuyv, int width, int height);
// Draws the boundary of a 0/255 mask in `colour` (1 px) onto `bgr`.
void draw_mask_outline(cv::Mat& bgr, const cv::Mat& mask, const cv::Scalar& colour);
// Tints the mask's pixels of `bgr` towards `colour` by `alpha`.
void tint_mask(cv::Mat& bgr, const cv::Mat& mask, const cv::Scalar& colour, double alpha);
// Cells (all BGR, any size) laid out row by row, each scaled to `cell_w` x
// `cell_h`, with an optional label per cell; background dark grey.
cv::Mat contact_sheet(const std::vector<std::vector<cv::Mat>>& rows, int cell_w, int cell_h,
                      const std::vector<std::vector<std::string>>& labels = {});
// cv::imwrite with an Error naming the file on failure.
Status write_png(const std::string& path, const cv::Mat& image);
// Raw bytes to a file (plain write: callers render into a temporary folder).
Status write_bytes(const std::string& path, const void* data, std::size_t size);

}  // namespace hullcap::tools
