// C3D motion-capture files (c3d.org, "The C3D File Format User Guide", Motion Lab
// Systems): a 512-byte header block, a parameter section of groups and parameters
// (POINT, ANALOG, TRIAL, ...), then the data, frame by frame: per point X, Y, Z and a
// residual word, followed by the frame's analog samples.
//
// Encodings read: processor byte (parameter section byte 4) = 83 + 1 Intel (little-
// endian IEEE), 2 DEC (little-endian 16-bit words, VAX F floats), 3 MIPS/SGI (big-
// endian IEEE); POINT:SCALE > 0 means 16-bit integers times the scale, < 0 means floats.
// The residual word (4th int16, or a float holding that int16 value) is negative for an
// invalid marker, which becomes NaN; otherwise its high byte is the camera mask (7 bits)
// and its low byte the residual divided by |POINT:SCALE|.
//
// Real files disagree with themselves, so sizes come from the parameters checked against
// the file length, never from the header alone: the frame count is TRIAL:ACTUAL_START/
// END_FIELD (32-bit, two int16 words), else POINT:FRAMES (16-bit, read unsigned; when
// the data bytes present show it wrapped past 65535 or was capped there, the bytes
// decide), else the header's first/last frame. The data start is POINT:DATA_START, else
// header word 9, whichever lies after the parameters and holds the frames. A parameter
// "next" pointer past the section's declared blocks is replaced by the record's own
// extent (c3d.org's SGI sample files store one byte-swapped). Every count
// is checked against the bytes present before anything is allocated; a file that does
// not hold what it declares throws std::runtime_error naming the file, the field or
// offset, and what was expected.
//
// The writer always writes Intel float with POINT, ANALOG and TRIAL groups.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <string>
#include <vector>

namespace mocap::formats {

enum class C3dProcessor { Intel, Dec, Mips };

struct C3dData {
  C3dProcessor processor = C3dProcessor::Intel;  // as read (writer always writes Intel float)
  double point_rate_hz = 0;
  int first_frame = 1;                    // header word 4 (1-based frame number of the first frame);
                                          // TRIAL:ACTUAL_START_FIELD when the file has it
  std::string point_units = "mm";         // POINT:UNITS, trimmed
  float point_scale = -1.0f;              // POINT:SCALE as read (negative: float data)
  std::vector<std::string> labels;        // POINT:LABELS (and LABEL2... when > 255 points), trimmed
  std::vector<std::string> descriptions;  // POINT:DESCRIPTIONS, trimmed (may be empty)
  int frames = 0;
  // positions[(frame * points + point) * 3 + axis], in point_units, already scaled;
  // NaN for an invalid (residual < 0) marker.
  std::vector<float> positions;
  std::vector<float> residuals;            // frames * points; -1 for invalid
  std::vector<std::uint8_t> camera_masks;  // frames * points (7 bits used)
  // Analog: kept for round trip, not interpreted.
  int analog_channels = 0;
  int analog_samples_per_frame = 0;  // analog rate / point rate
  double analog_rate_hz = 0;
  std::vector<std::string> analog_labels;
  std::vector<std::string> analog_units;  // ANALOG:UNITS, trimmed (may be empty)
  std::vector<float> analog;  // frames * samples_per_frame * channels, raw stored values (unscaled)
  std::vector<float> analog_scale, analog_offset;  // per channel, as in ANALOG:SCALE/OFFSET
  float analog_gen_scale = 1.0f;
  int points() const { return static_cast<int>(labels.size()); }
};

// Throws std::runtime_error naming the file, the field or byte offset, and what was
// expected, for a missing, truncated, corrupt or inconsistent file.
C3dData readC3d(const std::string& path);

// Intel, float. Atomic: writes PATH.tmp, fsyncs it and renames it over PATH, so that a
// kill or a failure during the write leaves the previous PATH (or none), never half a
// file, and a failure removes PATH.tmp. Throws std::runtime_error naming the path on
// I/O failure and
// std::invalid_argument when the vectors' sizes disagree with frames/points/channels.
// An invalid marker is one with a NaN coordinate or a negative residual; the residual
// is stored in units of |point_scale| (the scale is written negative), so residuals
// read from a file come back exactly.
void writeC3d(const std::string& path, const C3dData& data);

// Markers in metres as a fitting MarkerMatrix (3F x P, NaN for gaps); converts from
// point_units ("mm", "m", "cm", case-insensitive); other units throw std::runtime_error.
Eigen::MatrixXd markerMatrixMetres(const C3dData& data);

// Builds C3dData (units mm, float, no analog) from a 3F x P matrix in metres with NaN
// gaps. POINT:SCALE is set, as the C3D guide asks, to -(largest |coordinate| / 32000)
// so that a conversion to integer keeps the range. Throws std::invalid_argument for a
// row count not a multiple of 3, a label count not equal to the columns, or a rate
// that is not positive.
C3dData c3dFromMarkerMatrix(const Eigen::MatrixXd& w_m, const std::vector<std::string>& labels,
                            double rate_hz);

}  // namespace mocap::formats
