#include "formats/trc.h"

#include <charconv>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <stdexcept>

namespace mocap::formats {
namespace {

// Shortest text that reads back as the same double ("100", "59.94").
std::string shortest(double v) {
  char buf[64];
  const auto r = std::to_chars(buf, buf + sizeof buf, v);
  return std::string(buf, r.ptr);
}

}  // namespace

void writeTrc(const std::string& path, const Eigen::MatrixXd& w_m, const std::vector<std::string>& labels,
              double rate_hz, int first_frame) {
  if (w_m.rows() % 3 != 0)
    throw std::invalid_argument("writeTrc: " + std::to_string(w_m.rows()) +
                                " rows, expected a multiple of 3");
  if (static_cast<std::size_t>(w_m.cols()) != labels.size())
    throw std::invalid_argument("writeTrc: " + std::to_string(labels.size()) + " labels for " +
                                std::to_string(w_m.cols()) + " markers");
  if (!(rate_hz > 0) || !std::isfinite(rate_hz))
    throw std::invalid_argument("writeTrc: rate_hz must be finite and > 0");
  for (const std::string& l : labels)
    if (l.find_first_of("\t\r\n") != std::string::npos)
      throw std::invalid_argument("writeTrc: label '" + l + "' contains a tab or newline");
  const Eigen::Index F = w_m.rows() / 3, P = w_m.cols();

  std::ofstream out(path, std::ios::trunc);
  if (!out) throw std::runtime_error(path + ": cannot open for writing");
  const std::string rate = shortest(rate_hz);
  out << "PathFileType\t4\t(X/Y/Z)\t" << std::filesystem::path(path).filename().string() << "\n"
      << "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames"
         "\n"
      << rate << "\t" << rate << "\t" << F << "\t" << P << "\tmm\t" << rate << "\t" << first_frame << "\t"
      << F << "\n";
  // Every field is followed by a tab, as OpenSim's own writer does: its reader drops
  // an empty last field, so a row whose last marker is missing would otherwise come
  // up three columns short.
  out << "Frame#\tTime\t";
  for (const std::string& l : labels) out << l << "\t\t\t";
  out << "\n\t\t";
  for (Eigen::Index p = 1; p <= P; ++p) out << "X" << p << "\tY" << p << "\tZ" << p << "\t";
  out << "\n\n";

  std::string row;
  char buf[64];
  for (Eigen::Index f = 0; f < F; ++f) {
    std::snprintf(buf, sizeof buf, "%lld\t%.6f\t", static_cast<long long>(f + 1),
                  static_cast<double>(f) / rate_hz);
    row = buf;
    for (Eigen::Index p = 0; p < P; ++p) {
      const Eigen::Vector3d x_mm = w_m.block<3, 1>(3 * f, p) * 1000.0;
      if (!x_mm.allFinite()) {
        row += "\t\t\t";
        continue;
      }
      std::snprintf(buf, sizeof buf, "%.6f\t%.6f\t%.6f\t", x_mm.x(), x_mm.y(), x_mm.z());
      row += buf;
    }
    row += "\n";
    out << row;
  }
  out.close();
  if (!out) throw std::runtime_error(path + ": write error");
}

}  // namespace mocap::formats
