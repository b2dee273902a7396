// ssc::formats: everything ssc reads from and writes to disk.
#pragma once
#include "ssc/formats/error.h"
#include "ssc/formats/graph.h"
#include "ssc/formats/npy.h"
#include "ssc/formats/progress.h"
#include "ssc/formats/sscnet.h"
#include "ssc/formats/taxonomy.h"
#include "ssc/formats/tsdf.h"
#include "ssc/formats/volume.h"
