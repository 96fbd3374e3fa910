#include "sim_devices/subject.h"

#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <set>
#include <thread>

namespace mocap::sim {
namespace {

constexpr double kDeg = 3.14159265358979323846 / 180.0;

SubjectOptions withSta(double sta_m, double noise_m, std::uint64_t seed = 1) {
  SubjectOptions o;
  o.sta_rms_m = sta_m;
  o.noise_m = noise_m;
  o.seed = seed;
  return o;
}

std::vector<double> times(double duration_s, double rate_hz, double offset_s = 0.0) {
  std::vector<double> t;
  for (int i = 0; i < static_cast<int>(duration_s * rate_hz); ++i)
    t.push_back(offset_s + i / rate_hz);
  return t;
}

// Distance from p to the segment [a, b].
double distanceToSegment(const Eigen::Vector3d& p, const Eigen::Vector3d& a,
                         const Eigen::Vector3d& b) {
  const Eigen::Vector3d d = b - a;
  const double s = std::clamp((p - a).dot(d) / d.squaredNorm(), 0.0, 1.0);
  return (p - a - s * d).norm();
}

// Largest rotation between any two of the relative orientations (the range of motion).
double rangeOfMotionDeg(const std::vector<Eigen::Matrix3d>& parent_from_child) {
  double best = 0.0;
  for (std::size_t i = 0; i < parent_from_child.size(); ++i)
    for (std::size_t j = i + 1; j < parent_from_child.size(); ++j)
      best = std::max(best, Eigen::AngleAxisd(parent_from_child[i].transpose() *
                                              parent_from_child[j])
                                .angle());
  return best / kDeg;
}

std::vector<Eigen::Matrix3d> relativeRotations(const Subject& subject, const std::string& joint,
                                               const std::vector<double>& ts) {
  const JointDescription* d = nullptr;
  for (const auto& j : subject.joints())
    if (j.name == joint) d = &j;
  EXPECT_NE(d, nullptr) << joint;
  const int p = subject.segmentIndex(d->parent), c = subject.segmentIndex(d->child);
  std::vector<Eigen::Matrix3d> r;
  for (double t : ts) {
    const SubjectFrame f = subject.sample(t);
    r.push_back(f.bones[p].world_from_segment.linear().transpose() *
                f.bones[c].world_from_segment.linear());
  }
  return r;
}

std::vector<std::unique_ptr<Subject>> allSubjects(const SubjectOptions& o) {
  std::vector<std::unique_ptr<Subject>> s;
  for (const std::string& name : subjectScenarios()) s.push_back(makeSubject(name, o));
  return s;
}

void expectFramesIdentical(const SubjectFrame& a, const SubjectFrame& b) {
  ASSERT_EQ(a.markers_in_world.size(), b.markers_in_world.size());
  for (std::size_t i = 0; i < a.markers_in_world.size(); ++i)
    EXPECT_TRUE(a.markers_in_world[i] == b.markers_in_world[i]) << "marker " << i;
  ASSERT_EQ(a.bones.size(), b.bones.size());
  for (std::size_t i = 0; i < a.bones.size(); ++i)
    EXPECT_TRUE(a.bones[i].world_from_segment.matrix() == b.bones[i].world_from_segment.matrix());
  ASSERT_EQ(a.joints.size(), b.joints.size());
  for (std::size_t i = 0; i < a.joints.size(); ++i) {
    EXPECT_TRUE(a.joints[i].centre_in_world == b.joints[i].centre_in_world);
    EXPECT_TRUE(a.joints[i].axis_in_world == b.joints[i].axis_in_world);
  }
}

TEST(SubjectOptions, DefaultsAreValid) {
  std::string error;
  EXPECT_TRUE(SubjectOptions{}.IsValid(&error)) << error;
  EXPECT_TRUE(WandOptions{}.IsValid(&error)) << error;
}

TEST(SubjectOptions, RejectsOutOfRangeNamingTheField) {
  std::string error;
  SubjectOptions o;
  o.sta_rms_m = -0.001;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("sta_rms_m"), std::string::npos) << error;
  o = {};
  o.noise_m = std::nan("");
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("noise_m"), std::string::npos) << error;
  o = {};
  o.marker_diameter_m = 0.0;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("marker_diameter_m"), std::string::npos) << error;
  o = {};
  o.duration_hint_s = 0.5;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("duration_hint_s"), std::string::npos) << error;
  EXPECT_THROW(makeArm(o), std::invalid_argument);
}

TEST(WandOptions, RejectsEqualGapsAndBadLength) {
  std::string error;
  WandOptions w;
  w.middle_fraction = 0.52;
  EXPECT_FALSE(w.IsValid(&error));
  EXPECT_NE(error.find("middle_fraction"), std::string::npos) << error;
  w = {};
  w.length_m = 3.0;
  EXPECT_FALSE(w.IsValid(&error));
  EXPECT_NE(error.find("length_m"), std::string::npos) << error;
  EXPECT_THROW(makeWand(SubjectOptions{}, w), std::invalid_argument);
}

TEST(MakeSubject, BuildsEveryScenarioAndRejectsUnknownNames) {
  for (const std::string& name : subjectScenarios()) {
    const auto s = makeSubject(name, SubjectOptions{});
    EXPECT_EQ(s->name(), name);
  }
  EXPECT_THROW(makeSubject("octopus", SubjectOptions{}), std::invalid_argument);
}

TEST(SubjectSample, SameSeedGivesBitIdenticalFramesInAnyOrder) {
  const SubjectOptions o = withSta(0.005, 0.0005, 7);
  for (const std::string& name : subjectScenarios()) {
    const auto a = makeSubject(name, o), b = makeSubject(name, o);
    const std::vector<double> ts = {3.3, 0.0, 9.99, 1.25, 3.3};
    std::vector<SubjectFrame> fa;
    for (double t : ts) fa.push_back(a->sample(t));
    for (int i = static_cast<int>(ts.size()) - 1; i >= 0; --i) {
      SCOPED_TRACE(name + " t=" + std::to_string(ts[i]));
      expectFramesIdentical(fa[i], b->sample(ts[i]));
    }
  }
}

TEST(SubjectSample, DifferentSeedGivesDifferentMarkers) {
  for (const std::string& name : subjectScenarios()) {
    const auto a = makeSubject(name, withSta(0.005, 0.0005, 1));
    const auto b = makeSubject(name, withSta(0.005, 0.0005, 2));
    const SubjectFrame fa = a->sample(2.0), fb = b->sample(2.0);
    double max_diff = 0.0;
    for (std::size_t i = 0; i < fa.markers_in_world.size(); ++i)
      max_diff = std::max(max_diff, (fa.markers_in_world[i] - fb.markers_in_world[i]).norm());
    // The L-frame is static: only its noise differs. The others move differently.
    EXPECT_GT(max_diff, name == "lframe" ? 1e-4 : 0.02) << name;
  }
}

TEST(SubjectSample, ConcurrentCallsMatchSequentialOnes) {
  const auto arm = makeArm(withSta(0.005, 0.0005));
  const std::vector<double> ts = times(2.0, 100.0);
  std::vector<SubjectFrame> sequential;
  for (double t : ts) sequential.push_back(arm->sample(t));
  std::vector<SubjectFrame> parallel(ts.size());
  std::vector<std::thread> threads;
  for (int k = 0; k < 4; ++k)
    threads.emplace_back([&, k] {
      for (std::size_t i = k; i < ts.size(); i += 4) parallel[i] = arm->sample(ts[i]);
    });
  for (auto& t : threads) t.join();
  for (std::size_t i = 0; i < ts.size(); ++i) expectFramesIdentical(sequential[i], parallel[i]);
}

TEST(SubjectMarkers, CountsPerSegmentAndUniqueLabels) {
  for (bool dense : {false, true}) {
    SubjectOptions o;
    o.dense = dense;
    for (const auto* name : {"arm", "leg"}) {
      const auto s = makeSubject(name, o);
      std::set<std::string> labels;
      for (const auto& seg : s->segments()) {
        int n = 0;
        for (const auto& m : s->markers()) n += m.segment == seg.name;
        EXPECT_GE(n, dense ? 15 : 4) << name << " " << seg.name;
      }
      for (const auto& m : s->markers()) labels.insert(m.label);
      EXPECT_EQ(labels.size(), s->markers().size()) << name;
      EXPECT_EQ(s->sample(0.5).markers_in_world.size(), s->markers().size());
    }
  }
  EXPECT_EQ(makeWand(SubjectOptions{})->markers().size(), 3u);
  EXPECT_EQ(makeLFrame(SubjectOptions{})->markers().size(), 4u);
}

TEST(SubjectMarkers, RigidInTheirSegmentWithoutSoftTissueOrNoise) {
  for (bool dense : {false, true}) {
    SubjectOptions o;
    o.dense = dense;
    for (const auto& s : allSubjects(o)) {
      for (double t : times(10.0, 7.0, 0.013)) {
        const SubjectFrame f = s->sample(t);
        for (std::size_t m = 0; m < s->markers().size(); ++m) {
          const auto& d = s->markers()[m];
          const auto& pose = f.bones[s->segmentIndex(d.segment)].world_from_segment;
          EXPECT_LT((pose.inverse() * f.markers_in_world[m] - d.position_in_segment).norm(), 1e-12)
              << s->name() << " " << d.label << " t=" << t;
        }
      }
    }
  }
}

TEST(SubjectJoints, CentresAndHingeAxesFixedInParentAndChild) {
  for (const auto* name : {"arm", "leg"}) {
    const auto s = makeSubject(name, withSta(0.005, 0.0005));
    for (double t : times(10.0, 9.0, 0.021)) {
      const SubjectFrame f = s->sample(t);
      ASSERT_EQ(f.joints.size(), s->joints().size());
      for (std::size_t j = 0; j < s->joints().size(); ++j) {
        const JointDescription& d = s->joints()[j];
        const JointState& state = f.joints[j];
        EXPECT_EQ(state.name, d.name);
        const auto& world_from_parent = f.bones[s->segmentIndex(d.parent)].world_from_segment;
        const auto& world_from_child = f.bones[s->segmentIndex(d.child)].world_from_segment;
        EXPECT_LT((world_from_parent.inverse() * state.centre_in_world - d.centre_in_parent).norm(),
                  1e-9)
            << name << " " << d.name;
        EXPECT_LT((world_from_child.inverse() * state.centre_in_world - d.centre_in_child).norm(),
                  1e-9)
            << name << " " << d.name;
        if (d.type == JointType::Hinge) {
          EXPECT_NEAR(state.axis_in_world.norm(), 1.0, 1e-12);
          EXPECT_LT((world_from_parent.linear().transpose() * state.axis_in_world -
                     d.axis_in_parent).norm(), 1e-9);
          EXPECT_LT((world_from_child.linear().transpose() * state.axis_in_world -
                     d.axis_in_child).norm(), 1e-9);
        } else {
          EXPECT_EQ(state.axis_in_world, Eigen::Vector3d::Zero());
        }
      }
    }
  }
}

TEST(SubjectJoints, TypesAndTopologyAsDocumented) {
  const auto arm = makeArm(SubjectOptions{});
  ASSERT_EQ(arm->joints().size(), 2u);
  EXPECT_EQ(arm->joints()[0].name, "shoulder");
  EXPECT_EQ(arm->joints()[0].type, JointType::Ball);
  EXPECT_EQ(arm->joints()[0].parent, "thorax");
  EXPECT_EQ(arm->joints()[1].name, "elbow");
  EXPECT_EQ(arm->joints()[1].type, JointType::Hinge);
  EXPECT_EQ(arm->segments()[0].parent, "");
  const auto leg = makeLeg(SubjectOptions{});
  ASSERT_EQ(leg->joints().size(), 3u);
  EXPECT_EQ(leg->joints()[0].type, JointType::Ball);
  EXPECT_EQ(leg->joints()[1].type, JointType::Hinge);
  EXPECT_EQ(leg->joints()[2].type, JointType::Ball);
  EXPECT_EQ(leg->joints()[2].child, "foot");
  EXPECT_TRUE(makeWand(SubjectOptions{})->joints().empty());
}

// Per marker RMS of the displacement from the template in its segment frame.
std::vector<double> perMarkerRms(const Subject& s, const std::vector<double>& ts) {
  std::vector<double> sum(s.markers().size(), 0.0);
  for (double t : ts) {
    const SubjectFrame f = s.sample(t);
    for (std::size_t m = 0; m < sum.size(); ++m) {
      const auto& d = s.markers()[m];
      const auto& pose = f.bones[s.segmentIndex(d.segment)].world_from_segment;
      sum[m] += (pose.inverse() * f.markers_in_world[m] - d.position_in_segment).squaredNorm();
    }
  }
  for (double& v : sum) v = std::sqrt(v / static_cast<double>(ts.size()));
  return sum;
}

TEST(SoftTissue, RmsPerMarkerMatchesTheOption) {
  // Sampled at 37 Hz, off the grid the model was normalised on.
  for (const auto* name : {"arm", "leg"}) {
    for (double sta : {0.002, 0.01}) {
      const auto s = makeSubject(name, withSta(sta, 0.0, 3));
      const std::vector<double> rms = perMarkerRms(*s, times(10.0, 37.0, 0.005));
      for (std::size_t m = 0; m < rms.size(); ++m)
        EXPECT_NEAR(rms[m], sta, 0.1 * sta) << name << " " << s->markers()[m].label;
    }
  }
}

TEST(SoftTissue, ForearmArtefactFollowsTheElbowAngle) {
  // A forearm marker's artefact is linear + quadratic in the elbow angle plus a
  // sinusoid holding 0.35^2 / (1 + 0.35^2) = 11% of its energy: a quadratic regression on
  // the elbow angle (measured from the bones) must explain about 89% of the variance.
  const auto arm = makeArm(withSta(0.005, 0.0));
  const Eigen::Vector3d axis = arm->joints()[1].axis_in_parent;
  const Eigen::Vector3d u = (Eigen::Vector3d::UnitZ() - axis.z() * axis).normalized();
  const Eigen::Vector3d v = axis.cross(u);
  const std::vector<double> ts = times(10.0, 50.0);
  std::vector<SubjectFrame> frames;
  Eigen::MatrixXd design(ts.size(), 3);
  for (std::size_t i = 0; i < ts.size(); ++i) {
    frames.push_back(arm->sample(ts[i]));
    const Eigen::Vector3d f = frames[i].bones[1].world_from_segment.linear().transpose() *
                              frames[i].bones[2].world_from_segment.linear().col(2);
    const double elbow = std::atan2(f.dot(v), f.dot(u));
    design.row(i) << 1.0, elbow, elbow * elbow;
  }
  for (std::size_t m = 0; m < arm->markers().size(); ++m) {
    const auto& d = arm->markers()[m];
    if (d.segment != "forearm") continue;
    Eigen::MatrixXd delta(ts.size(), 3);
    for (std::size_t i = 0; i < ts.size(); ++i)
      delta.row(i) = (frames[i].bones[2].world_from_segment.inverse() *
                          frames[i].markers_in_world[m] -
                      d.position_in_segment)
                         .transpose();
    const Eigen::MatrixXd fit = design * design.colPivHouseholderQr().solve(delta);
    const double residual = (delta - fit).squaredNorm();
    const double total = (delta.rowwise() - delta.colwise().mean()).squaredNorm();
    EXPECT_GT(1.0 - residual / total, 0.8) << d.label;
    EXPECT_LT(1.0 - residual / total, 0.97) << d.label;  // the sinusoid is really there
  }
}

TEST(Noise, PerAxisSigmaMatchesTheOption) {
  for (const auto* name : {"lframe", "arm"}) {
    const double sigma = 0.0005;
    const auto noisy = makeSubject(name, withSta(0.0, sigma, 5));
    const auto clean = makeSubject(name, withSta(0.0, 0.0, 5));
    Eigen::Vector3d sum = Eigen::Vector3d::Zero(), sum_sq = Eigen::Vector3d::Zero();
    double cross = 0.0;
    int n = 0;
    for (double t : times(10.0, 100.0)) {
      const SubjectFrame a = noisy->sample(t), b = clean->sample(t);
      for (std::size_t m = 0; m < a.markers_in_world.size(); ++m) {
        const Eigen::Vector3d e = a.markers_in_world[m] - b.markers_in_world[m];
        sum += e;
        sum_sq += e.cwiseProduct(e);
        cross += e.x() * e.y();
        ++n;
      }
    }
    for (int k = 0; k < 3; ++k) {
      const double mean = sum[k] / n;
      EXPECT_NEAR(std::sqrt(sum_sq[k] / n - mean * mean), sigma, 0.1 * sigma)
          << name << " axis " << k;
      EXPECT_LT(std::abs(mean), 5.0 * sigma / std::sqrt(n)) << name;
    }
    EXPECT_LT(std::abs(cross / n) / (sigma * sigma), 0.05) << name;  // axes independent
  }
}

TEST(SubjectMotion, MarkersStayInsideTheCaptureVolume) {
  for (bool dense : {false, true}) {
    SubjectOptions o = withSta(0.01, 0.001, 11);
    o.dense = dense;
    for (const auto& s : allSubjects(o)) {
      double lo_z = 1e9, hi_z = -1e9, hi_xy = 0.0;
      for (double t : times(10.0, 50.0)) {
        for (const auto& p : s->sample(t).markers_in_world) {
          lo_z = std::min(lo_z, p.z());
          hi_z = std::max(hi_z, p.z());
          hi_xy = std::max({hi_xy, std::abs(p.x()), std::abs(p.y())});
        }
      }
      EXPECT_GE(lo_z, 0.0) << s->name();
      EXPECT_LE(hi_z, 2.0) << s->name();
      EXPECT_LE(hi_xy, 1.5) << s->name();
    }
  }
}

TEST(SubjectMotion, ArmRangeOfMotion) {
  const auto arm = makeArm(SubjectOptions{});
  const std::vector<double> ts = times(10.0, 20.0);
  EXPECT_GE(rangeOfMotionDeg(relativeRotations(*arm, "shoulder", ts)), 60.0);
  EXPECT_GE(rangeOfMotionDeg(relativeRotations(*arm, "elbow", ts)), 90.0);
}

TEST(SubjectMotion, LegRangeOfMotionAndCadence) {
  const auto leg = makeLeg(SubjectOptions{});
  const std::vector<double> ts = times(10.0, 50.0);
  EXPECT_GE(rangeOfMotionDeg(relativeRotations(*leg, "hip", ts)), 40.0);
  EXPECT_GE(rangeOfMotionDeg(relativeRotations(*leg, "knee", ts)), 85.0);
  EXPECT_GE(rangeOfMotionDeg(relativeRotations(*leg, "ankle", ts)), 30.0);
  // Count knee flexion peaks (swing phase, > 80 deg): one per stride, 1.4 +- 3% Hz.
  const auto knee = relativeRotations(*leg, "knee", ts);
  int peaks = 0;
  bool high = false;
  for (const auto& r : knee) {
    const double angle = Eigen::AngleAxisd(r).angle() / kDeg;
    if (!high && angle > 80.0) ++peaks;
    if (angle > 80.0) high = true;
    if (angle < 50.0) high = false;
  }
  EXPECT_GE(peaks, 13);
  EXPECT_LE(peaks, 15);
}

TEST(SubjectMotion, LegJogsAroundTheCircleWithTheFootReachingTheFloor) {
  const auto leg = makeLeg(SubjectOptions{});
  const std::vector<double> ts = times(10.0, 50.0);
  double lowest = 1e9, path = 0.0;
  Eigen::Vector3d previous = leg->sample(0.0).bones[0].world_from_segment.translation();
  for (double t : ts) {
    const SubjectFrame f = leg->sample(t);
    const Eigen::Vector3d pelvis = f.bones[0].world_from_segment.translation();
    EXPECT_NEAR(pelvis.head<2>().norm(), 0.9, 1e-9);
    path += (pelvis - previous).head<2>().norm();
    previous = pelvis;
    const Capsule& foot = f.occluders[3];
    lowest = std::min(lowest, std::min(foot.a_in_world.z(), foot.b_in_world.z()) - foot.radius_m);
  }
  EXPECT_NEAR(lowest, 0.0, 0.001);
  EXPECT_NEAR(path / ts.back(), 2.0, 0.1);  // m/s
}

TEST(SubjectMotion, LegPelvisBouncesAtJoggingHeight) {
  const auto leg = makeLeg(SubjectOptions{});
  double lo = 1e9, hi = -1e9, on_floor = 0;
  const std::vector<double> ts = times(10.0, 100.0);
  for (double t : ts) {
    const SubjectFrame f = leg->sample(t);
    const double z = f.bones[0].world_from_segment.translation().z();
    lo = std::min(lo, z);
    hi = std::max(hi, z);
    const Capsule& foot = f.occluders[3];
    on_floor += std::min(foot.a_in_world.z(), foot.b_in_world.z()) - foot.radius_m < 0.02;
  }
  EXPECT_GT(lo, 0.8);
  EXPECT_LT(hi, 1.05);
  EXPECT_GT(hi - lo, 0.04);  // running vertical oscillation is 6-10 cm
  EXPECT_LT(hi - lo, 0.14);
  // The right foot is within 2 cm of the floor for roughly its stance phase.
  EXPECT_GT(on_floor / ts.size(), 0.3);
  EXPECT_LT(on_floor / ts.size(), 0.65);
}

TEST(SubjectMotion, ArmSubjectStandsNearTheCentre) {
  const auto arm = makeArm(SubjectOptions{});
  for (double t : times(10.0, 10.0)) {
    const Eigen::Vector3d base = arm->sample(t).bones[0].world_from_segment.translation();
    EXPECT_LT(base.head<2>().norm(), 0.05);
    EXPECT_NEAR(base.z(), 1.0, 0.011);
  }
}

TEST(Wand, SpacingAndCollinearity) {
  WandOptions w;
  const auto wand = makeWand(SubjectOptions{}, w);
  for (double t : times(10.0, 5.0)) {
    const SubjectFrame f = wand->sample(t);
    const auto& p = f.markers_in_world;
    EXPECT_NEAR((p[1] - p[0]).norm(), 0.2, 1e-12);
    EXPECT_NEAR((p[2] - p[1]).norm(), 0.3, 1e-12);
    EXPECT_NEAR((p[2] - p[0]).norm(), 0.5, 1e-12);
    EXPECT_LT((p[1] - p[0]).cross(p[2] - p[0]).norm(), 1e-12);
    EXPECT_TRUE(f.occluders.empty());
  }
}

TEST(Wand, CoversTheVolumeAndSweepsAllDirectionsInAMinute) {
  // A wand session needs about a minute: at a peak speed near 2 m/s a 10 s path is
  // only ~13 m long, too short to visit every part of a 3 x 3 x 2 m volume.
  for (std::uint64_t seed : {1u, 2u, 3u}) {
    const auto wand = makeWand(withSta(0, 0, seed));
    Eigen::Vector3d lo = Eigen::Vector3d::Constant(1e9), hi = -lo;
    std::set<int> cells;  // 3 x 3 x 3 grid over the volume
    std::vector<Eigen::Vector3d> directions;
    for (double t : times(60.0, 20.0)) {
      const auto& p = wand->sample(t).markers_in_world;
      const Eigen::Vector3d centre = 0.5 * (p[0] + p[2]);
      lo = lo.cwiseMin(centre);
      hi = hi.cwiseMax(centre);
      const int cx = std::clamp(static_cast<int>((centre.x() + 1.5) / 1.0), 0, 2);
      const int cy = std::clamp(static_cast<int>((centre.y() + 1.5) / 1.0), 0, 2);
      const int cz = std::clamp(static_cast<int>(centre.z() / (2.0 / 3.0)), 0, 2);
      cells.insert(9 * cx + 3 * cy + cz);
      directions.push_back((p[2] - p[0]).normalized());
    }
    // The centre may reach +-1.15 m in x, y and 0.35..1.65 m in z.
    EXPECT_GT(hi.x() - lo.x(), 1.9) << seed;
    EXPECT_GT(hi.y() - lo.y(), 1.9) << seed;
    EXPECT_GT(hi.z() - lo.z(), 1.1) << seed;
    EXPECT_GE(cells.size(), 23u) << seed;
    // Every one of the 26 directions to a cube's faces, edges and corners is approached
    // within 30 deg (21 deg at worst over seeds 1-30).
    for (int dx = -1; dx <= 1; ++dx)
      for (int dy = -1; dy <= 1; ++dy)
        for (int dz = -1; dz <= 1; ++dz) {
          if (dx == 0 && dy == 0 && dz == 0) continue;
          const Eigen::Vector3d target = Eigen::Vector3d(dx, dy, dz).normalized();
          double best = -1.0;
          for (const auto& d : directions) best = std::max(best, d.dot(target));
          EXPECT_GT(best, std::cos(30.0 * kDeg)) << seed << " " << dx << dy << dz;
        }
  }
}

TEST(LFrame, RightHandedOnTheFloorAtTheDocumentedPose) {
  SubjectOptions o;
  const auto lf = makeLFrame(o);
  const SubjectFrame f = lf->sample(1.0);
  const auto& p = f.markers_in_world;
  const double r = 0.5 * o.marker_diameter_m;
  for (const auto& m : p) EXPECT_NEAR(m.z(), r, 1e-12);
  const Eigen::Vector3d corner = p[lf->markerIndex("LF_CORNER")];
  const Eigen::Vector3d mid = p[lf->markerIndex("LF_LONG_MID")];
  const Eigen::Vector3d end = p[lf->markerIndex("LF_LONG_END")];
  const Eigen::Vector3d shorter = p[lf->markerIndex("LF_SHORT_END")];
  EXPECT_NEAR((end - corner).norm(), 0.50, 1e-12);
  EXPECT_NEAR((mid - corner).norm(), 0.18, 1e-12);
  EXPECT_NEAR((shorter - corner).norm(), 0.30, 1e-12);
  EXPECT_NEAR((end - corner).dot(shorter - corner), 0.0, 1e-12);
  EXPECT_LT((mid - corner).cross(end - corner).norm(), 1e-12);
  // Right-handed: long arm x short arm points up.
  EXPECT_GT((end - corner).cross(shorter - corner).normalized().z(), 1.0 - 1e-12);
  const Eigen::Isometry3d& pose = f.bones[0].world_from_segment;
  EXPECT_NEAR(Eigen::AngleAxisd(pose.linear()).angle(), 7.0 * kDeg, 1e-12);
  EXPECT_LT((pose.translation() - Eigen::Vector3d(0.12, -0.08, 0.0)).norm(), 1e-12);
  EXPECT_LT((corner - Eigen::Vector3d(0.12, -0.08, r)).norm(), 1e-12);
  EXPECT_TRUE(f.occluders.empty());
}

TEST(MarkerLayout, AsymmetricAndSpacedWithinEverySegment) {
  for (bool dense : {false, true}) {
    SubjectOptions o;
    o.dense = dense;
    for (const auto* name : {"arm", "leg"}) {
      const auto s = makeSubject(name, o);
      for (const auto& seg : s->segments()) {
        std::vector<Eigen::Vector3d> p;
        for (const auto& m : s->markers())
          if (m.segment == seg.name) p.push_back(m.position_in_segment);
        std::vector<double> d;
        for (std::size_t i = 0; i < p.size(); ++i)
          for (std::size_t j = i + 1; j < p.size(); ++j) d.push_back((p[i] - p[j]).norm());
        std::sort(d.begin(), d.end());
        // 40 mm for 4 markers; dense layouts may fall back to 30 mm where the skin is scarce.
        EXPECT_GE(d.front(), (dense ? 0.030 : 0.040) - 1e-12) << name << " " << seg.name;
        if (!dense) {
          // Every pairwise distance differs from every other by >= 15 mm.
          for (std::size_t i = 1; i < d.size(); ++i)
            EXPECT_GE(d[i] - d[i - 1], 0.015 - 1e-12) << name << " " << seg.name;
        } else {
          // Each marker's sorted distances to the others identify it.
          std::vector<std::vector<double>> sig(p.size());
          for (std::size_t i = 0; i < p.size(); ++i) {
            for (std::size_t j = 0; j < p.size(); ++j)
              if (j != i) sig[i].push_back((p[i] - p[j]).norm());
            std::sort(sig[i].begin(), sig[i].end());
          }
          for (std::size_t i = 0; i < p.size(); ++i)
            for (std::size_t j = i + 1; j < p.size(); ++j) {
              double gap = 0.0;
              for (std::size_t k = 0; k < sig[i].size(); ++k)
                gap = std::max(gap, std::abs(sig[i][k] - sig[j][k]));
              EXPECT_GE(gap, 0.005 - 1e-12) << name << " " << seg.name << " " << i << "," << j;
            }
        }
        // Not coplanar: the mirror image cannot be rotated onto the layout.
        Eigen::Matrix3Xd m(3, p.size());
        for (std::size_t i = 0; i < p.size(); ++i) m.col(i) = p[i];
        m.colwise() -= m.rowwise().mean();
        const Eigen::JacobiSVD<Eigen::Matrix3Xd> svd(m);
        EXPECT_GE(svd.singularValues()[2] / std::sqrt(double(p.size())), 0.004 - 1e-12)
            << name << " " << seg.name;
      }
    }
  }
}

TEST(MarkerLayout, IndependentOfSeedAndOnTheSkin) {
  for (const auto* name : {"arm", "leg"}) {
    const auto a = makeSubject(name, withSta(0, 0, 1)), b = makeSubject(name, withSta(0, 0, 99));
    const SubjectOptions o;
    const SubjectFrame f = a->sample(0.0);
    for (std::size_t m = 0; m < a->markers().size(); ++m) {
      EXPECT_EQ(a->markers()[m].position_in_segment, b->markers()[m].position_in_segment);
      // Distance from its own capsule = capsule radius + marker radius + 2 mm.
      const auto& d = a->markers()[m];
      const int s = a->segmentIndex(d.segment);
      const Capsule& c = f.occluders[s];
      const Eigen::Vector3d in_world = f.bones[s].world_from_segment * d.position_in_segment;
      EXPECT_NEAR(distanceToSegment(in_world, c.a_in_world, c.b_in_world),
                  c.radius_m + 0.5 * o.marker_diameter_m + 0.002, 1e-12)
          << name << " " << d.label;
    }
  }
}

TEST(SubjectOccluders, MarkersStayOutsideOtherBodyParts) {
  for (bool dense : {false, true}) {
    for (std::uint64_t seed : {1u, 7u, 13u})
    for (const auto* name : {"arm", "leg"}) {
      SubjectOptions o;
      o.dense = dense;
      o.seed = seed;
      const auto s = makeSubject(name, o);
      int inside = 0, total = 0;
      double worst = 1e9;
      for (double t : times(10.0, 50.0)) {
        const SubjectFrame f = s->sample(t);
        ASSERT_EQ(f.occluders.size(), s->segments().size());
        for (std::size_t m = 0; m < f.markers_in_world.size(); ++m) {
          const int own = s->segmentIndex(s->markers()[m].segment);
          for (std::size_t c = 0; c < f.occluders.size(); ++c) {
            if (static_cast<int>(c) == own) continue;
            const Capsule& cap = f.occluders[c];
            const double clearance =
                distanceToSegment(f.markers_in_world[m], cap.a_in_world, cap.b_in_world) -
                cap.radius_m;
            worst = std::min(worst, clearance);
            inside += clearance < 0.0;
            ++total;
          }
        }
      }
      EXPECT_EQ(inside, 0) << name << (dense ? " dense" : "") << " seed " << seed
                           << ": worst clearance " << worst
                           << " m over " << total << " checks";
    }
  }
}

}  // namespace
}  // namespace mocap::sim
