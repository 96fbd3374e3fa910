// TRC marker files ("Track Row Column", Motion Analysis Corp.), the marker format that
// OpenSim reads for inverse kinematics. Tab-separated text:
//
//   PathFileType  4  (X/Y/Z)  <file name>
//   DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
//   <values of the line above>
//   Frame#  Time  <label 1>  ""  ""  <label 2>  ""  "" ...
//   ""  ""  X1  Y1  Z1  X2 ...
//   <blank line>
//   1  0.000000  x  y  z ...        one row per frame, frame numbers from 1
//
// Coordinates are written in millimetres with 6 decimals (nanometres); a missing marker
// writes three empty fields. As OpenSim's own writer does, every field of the label,
// component and data lines is followed by a tab (OpenSim's reader drops an empty last
// field, so a row ending in a missing marker would otherwise come up short). Rows are numbered from 1 and
// timed from 0 s; the caller's first_frame (e.g. a C3D file's first frame number) goes to OrigDataStartFrame.
#pragma once

#include <Eigen/Core>
#include <string>
#include <vector>

namespace mocap::formats {

// w_m: 3F x P metres, NaN gaps; writes millimetres. Throws std::runtime_error naming the
// path on I/O failure, std::invalid_argument for a row count not a multiple of 3, a label
// count not equal to the columns, a rate that is not positive, or a label containing a tab
// or newline (which would break the columns).
void writeTrc(const std::string& path, const Eigen::MatrixXd& w_m, const std::vector<std::string>& labels,
              double rate_hz, int first_frame = 1);

}  // namespace mocap::formats
