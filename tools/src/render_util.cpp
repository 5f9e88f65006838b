#include "render_util.hpp"

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "hullcap/sim/studio.hpp"

namespace hullcap::tools {

cv::Mat yuyv_to_bgr(const std::uint8_t* yuyv, int width, int height) {
  cv::Mat rgb(height, width, CV_8UC3);
  sim::yuyv_to_rgb(yuyv, width, height, rgb.ptr<std::uint8_t>());
  cv::Mat bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  return bgr;
}

void draw_mask_outline(cv::Mat& bgr, const cv::Mat& mask, const cv::Scalar& colour) {
  std::vector<std::vector<cv::Point>> contours;
  cv::Mat m = mask.clone();
  cv::findContours(m, contours, cv::RETR_LIST, cv::CHAIN_APPROX_NONE);
  cv::drawContours(bgr, contours, -1, colour, 1, cv::LINE_8);
}

void tint_mask(cv::Mat& bgr, const cv::Mat& mask, const cv::Scalar& colour, double alpha) {
  cv::Mat solid(bgr.size(), bgr.type(), colour);
  cv::Mat blended;
  cv::addWeighted(bgr, 1.0 - alpha, solid, alpha, 0.0, blended);
  blended.copyTo(bgr, mask);
}

cv::Mat contact_sheet(const std::vector<std::vector<cv::Mat>>& rows, int cell_w, int cell_h,
                      const std::vector<std::vector<std::string>>& labels) {
  std::size_t cols = 0;
  for (const auto& r : rows) cols = std::max(cols, r.size());
  const int gap = 4;
  cv::Mat sheet(static_cast<int>(rows.size()) * (cell_h + gap) + gap, static_cast<int>(cols) * (cell_w + gap) + gap,
                CV_8UC3, cv::Scalar(40, 40, 40));
  for (std::size_t r = 0; r < rows.size(); ++r) {
    for (std::size_t c = 0; c < rows[r].size(); ++c) {
      if (rows[r][c].empty()) continue;
      cv::Mat cell;
      cv::resize(rows[r][c], cell, cv::Size(cell_w, cell_h), 0, 0, cv::INTER_AREA);
      if (cell.channels() == 1) cv::cvtColor(cell, cell, cv::COLOR_GRAY2BGR);
      const cv::Rect at(gap + static_cast<int>(c) * (cell_w + gap), gap + static_cast<int>(r) * (cell_h + gap), cell_w,
                        cell_h);
      cell.copyTo(sheet(at));
      if (r < labels.size() && c < labels[r].size() && !labels[r][c].empty()) {
        const cv::Point org(at.x + 4, at.y + 14);
        cv::putText(sheet, labels[r][c], org, cv::FONT_HERSHEY_SIMPLEX, 0.4, cv::Scalar(0, 0, 0), 3, cv::LINE_AA);
        cv::putText(sheet, labels[r][c], org, cv::FONT_HERSHEY_SIMPLEX, 0.4, cv::Scalar(255, 255, 255), 1, cv::LINE_AA);
      }
    }
  }
  return sheet;
}

Status write_png(const std::string& path, const cv::Mat& image) {
  bool ok = false;
  try {
    ok = cv::imwrite(path, image, {cv::IMWRITE_PNG_COMPRESSION, 3});
  } catch (const cv::Exception& e) {
    return make_error(path, "", std::string("cannot write PNG: ") + e.what());
  }
  if (!ok) return make_error(path, "", "cannot write PNG");
  return {};
}

Status write_bytes(const std::string& path, const void* data, std::size_t size) {
  std::FILE* f = std::fopen(path.c_str(), "wb");
  if (!f) return make_error(path, "", std::strerror(errno));
  const bool ok = std::fwrite(data, 1, size, f) == size;
  const bool closed = std::fclose(f) == 0;
  if (!ok || !closed) return make_error(path, "", "write failed (disk full?)");
  return {};
}

}  // namespace hullcap::tools
