# Which drives train, which choose (validation) and which are reported (test).
#
# The rule was fixed before any figure was looked at, by drive name alone: within each vehicle
# the drives sorted by name; KITTI: every 4th from the 2nd validation, every 4th from the 4th
# test, the rest training; WID: the two last recorded test, the one before them validation;
# gnssimu (one drive): its last 90 s test, the 29 s before them validation, the rest training
# (a time split, one 1 s window apart). A threshold, sigma, seed or recipe is chosen on the
# validation drives only; the test drives are scored once, with what was chosen. The
# leave-one-drive-out and leave-one-vehicle-out protocols rotate over all drives of a vehicle
# (or all vehicles) and use this file for the vehicle of each drive.
#
# odonetlab/splits.py reads it (and refuses a drive that is missing or listed twice);
# tools/evaluate.py --split ROLE scores the drives of one role.
format: odonet-splits/1
vehicles:
  wid:
    description: Skoda Roomster, Xsens DOT consumer MEMS on the body
    train:
      - wid_trial02
      - wid_trial03
      - wid_trial04
    validation:
      - wid_trial06
    test:
      - wid_trial07
      - wid_trial08
  gnssimu:
    description: car with a roof-mounted MEMS IMU, mounted upside down and yawed
    # before_end_s: [from, to] seconds before the drive's last IMU sample
    train:
      - {drive: gnssimu_drive0708a, before_end_s: [.inf, 121]}
    validation:
      - {drive: gnssimu_drive0708a, before_end_s: [120, 91]}
    test:
      - {drive: gnssimu_drive0708a, before_end_s: [90, 0]}
  kitti:
    description: VW Passat (KITTI), OXTS RT3003 GNSS/INS unit's IMU
    train:
      - kitti_0926_0009
      - kitti_0926_0015
      - kitti_0926_0019
      - kitti_0926_0023
      - kitti_0926_0029
      - kitti_0926_0036
      - kitti_0926_0051
      - kitti_0926_0057
      - kitti_0926_0061
      - kitti_0926_0070
      - kitti_0926_0086
      - kitti_0926_0091
      - kitti_0926_0095
      - kitti_0926_0101
      - kitti_0926_0117
      - kitti_0928_0039
      - kitti_0929_0071
      - kitti_0930_0018
      - kitti_0930_0027
      - kitti_0930_0033
    validation:
      - kitti_0926_0014
      - kitti_0926_0022
      - kitti_0926_0032
      - kitti_0926_0056
      - kitti_0926_0064
      - kitti_0926_0087
      - kitti_0926_0096
      - kitti_0928_0002
      - kitti_0930_0016
      - kitti_0930_0028
    test:
      - kitti_0926_0018
      - kitti_0926_0028
      - kitti_0926_0039
      - kitti_0926_0059
      - kitti_0926_0084
      - kitti_0926_0093
      - kitti_0926_0104
      - kitti_0929_0004
      - kitti_0930_0020
      - kitti_0930_0034
